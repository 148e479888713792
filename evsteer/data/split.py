"""The protocol on windows: alternating train/test sequences, a validation split of whole training sequences, the
training filters, and the label normalisation (Maqueda et al., Sections 3.2.1 and 4.1); and the split of Hu et al.
(ITSC 2020): the first share of each recording trains, the rest tests."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np


def alternating_sequences(
    t_start: np.ndarray, t_origin: int, train_us: int, test_us: int
) -> tuple[np.ndarray, np.ndarray]:
    """Sequence of each window of one recording, cut from ``t_origin`` as train_us train, test_us test, train, ...

    A window belongs to the sequence its start falls in. Returns ``(sequence id, is_train)``; ids count the
    sequences from 0 in time order (even = train, odd = test).
    """
    if train_us <= 0 or test_us <= 0:
        raise ValueError(f"sequence lengths must be > 0, got train {train_us} µs, test {test_us} µs")
    offset = np.asarray(t_start, np.int64) - int(t_origin)
    cycle, phase = np.divmod(offset, train_us + test_us)
    is_train = phase < train_us
    return 2 * cycle + (~is_train), is_train


def near_boundary(
    t_start: np.ndarray, t_end: np.ndarray, t_origin: int, train_us: int, test_us: int, guard_us: int
) -> np.ndarray:
    """Windows that come within ``guard_us`` of another sequence (as cut by ``alternating_sequences``): their
    label (taken after the window end) or a recurrent model's context (before its start) could reach across a
    train/test boundary. All False when ``guard_us`` is 0."""
    return near_other_sequence(
        t_start, t_end, lambda t: alternating_sequences(t, t_origin, train_us, test_us)[0], guard_us
    )


def near_other_sequence(
    t_start: np.ndarray, t_end: np.ndarray, sequence_of: Callable[[np.ndarray], np.ndarray], guard_us: int
) -> np.ndarray:
    """Windows that come within ``guard_us`` of a time that ``sequence_of`` (times -> sequence ids) puts in another
    sequence than their start. All False when ``guard_us`` is 0."""
    if guard_us < 0:
        raise ValueError(f"guard must be >= 0, got {guard_us} µs")
    t_start, t_end = np.asarray(t_start, np.int64), np.asarray(t_end, np.int64)
    if guard_us == 0 or len(t_start) == 0:
        return np.zeros(len(t_start), bool)
    own = sequence_of(t_start)
    # the recording's own start and end are no boundaries: nothing lies beyond them
    before = sequence_of(np.maximum(t_start - guard_us, t_start.min()))
    after = sequence_of(np.minimum(t_end - 1 + guard_us, t_end.max() - 1))
    return (before != own) | (after != own)


TRAIN_PART, TEST_PART, VAL_PART = 0, 1, 2  # the sequence ids of ``fraction_parts``


def fraction_parts(
    t_start: np.ndarray, t_first: int, t_stop: int, train_fraction: float, val_fraction: float
) -> np.ndarray:
    """Part of each window when the first ``train_fraction`` of the time span [t_first, t_stop) is the training
    portion and the rest the test portion (Hu et al. 2020: 0.7), with the last ``val_fraction`` of the training
    portion held out for validation (their code validates on the test set; a selection on it would flatter).

    A window belongs to the part its start falls in, as in ``alternating_sequences``; times before ``t_first``
    count as training and from ``t_stop`` on as test, so that the span's ends are no boundaries. Returns the
    sequence ids ``TRAIN_PART``, ``VAL_PART`` (both even: the training portion) or ``TEST_PART``.
    """
    if not 0.0 < train_fraction < 1.0:
        raise ValueError(f"train fraction must be in (0, 1), got {train_fraction}")
    if not 0.0 <= val_fraction < 1.0:
        raise ValueError(f"validation fraction must be in [0, 1), got {val_fraction}")
    if t_stop <= t_first:
        raise ValueError(f"the time span [{t_first}, {t_stop}) µs is empty")
    test_from = t_first + train_fraction * (t_stop - t_first)
    val_from = test_from - val_fraction * (test_from - t_first)
    t = np.asarray(t_start, np.int64)
    return np.where(t >= test_from, TEST_PART, np.where(t >= val_from, VAL_PART, TRAIN_PART)).astype(np.int64)


def choose_validation(train_sequences: np.ndarray, fraction: float, rng: np.random.Generator) -> np.ndarray:
    """A random ``fraction`` of the given (unique) training sequence ids, at least one when fraction > 0 and
    at least two sequences exist, so that training keeps at least one."""
    if not 0.0 <= fraction < 1.0:
        raise ValueError(f"validation fraction must be in [0, 1), got {fraction}")
    n = len(train_sequences)
    n_val = int(round(fraction * n))
    if fraction > 0 and n >= 2:
        n_val = min(max(n_val, 1), n - 1)
    else:
        n_val = min(n_val, max(n - 1, 0))
    return np.sort(rng.choice(train_sequences, n_val, replace=False)) if n_val else np.zeros(0, train_sequences.dtype)


@dataclass(frozen=True)
class SampleFilter:
    """Which samples a split keeps: speed at least ``min_speed_kmh`` (None: no limit), and only a random
    ``small_angle_keep`` share of those with |angle| < ``small_angle_deg`` (None: keep all)."""

    min_speed_kmh: float | None = None
    small_angle_deg: float | None = None
    small_angle_keep: float = 1.0

    def keep(self, angle_deg: np.ndarray, speed_kmh: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        keep = np.ones(len(angle_deg), bool)
        if self.min_speed_kmh is not None:
            keep &= speed_kmh >= self.min_speed_kmh
        if self.small_angle_deg is not None and self.small_angle_keep < 1.0:
            small = np.abs(angle_deg) < self.small_angle_deg
            keep &= ~small | (rng.random(len(angle_deg)) < self.small_angle_keep)
        return keep


@dataclass(frozen=True)
class LabelNormalizer:
    """Trim at ``mean +- trim_sigma * std`` of the training labels and map that range linearly onto [-1, 1]."""

    mean_deg: float
    std_deg: float
    trim_sigma: float

    @classmethod
    def fit(cls, train_deg: np.ndarray, trim_sigma: float) -> LabelNormalizer:
        if len(train_deg) == 0:
            raise ValueError("no training samples to fit the label normalisation on")
        if trim_sigma <= 0:
            raise ValueError(f"trim_sigma must be > 0, got {trim_sigma}")
        std = float(np.std(train_deg))
        return cls(float(np.mean(train_deg)), std if std > 0 else 1.0, float(trim_sigma))

    @property
    def half_range_deg(self) -> float:
        return self.trim_sigma * self.std_deg

    def normalize(self, deg: np.ndarray) -> np.ndarray:
        return np.clip((np.asarray(deg, np.float64) - self.mean_deg) / self.half_range_deg, -1.0, 1.0).astype(
            np.float32
        )

    def denormalize(self, norm: np.ndarray) -> np.ndarray:
        return (np.asarray(norm, np.float64) * self.half_range_deg + self.mean_deg).astype(np.float32)

    def as_dict(self) -> dict:
        return {
            "mean_deg": self.mean_deg,
            "std_deg": self.std_deg,
            "trim_sigma": self.trim_sigma,
            "low_deg": self.mean_deg - self.half_range_deg,
            "high_deg": self.mean_deg + self.half_range_deg,
        }
