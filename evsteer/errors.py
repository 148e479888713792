"""A user's mistake in the command line, the config or the data gets one line on stderr and exit status 2.

The line names the key or file, the problem and the fix; the traceback appears only with ``HYDRA_FULL_ERROR=1``,
Hydra's own switch. Hydra reports errors in ``hydra._internal.utils.run_and_report``, which prints its short form
(the message, then a hint line) only for its own ``CompactHydraException`` and exits 1, and a job's error with a
line of its own before the traceback. So the mistakes of a job end it here, in one line, before Hydra sees them
(``user_errors_in_one_line``), and ``reports_user_errors`` asks Hydra to raise the mistakes it finds while it
composes the config (an unknown option, a value of the wrong type) and reports them the same way; anything else
goes back to Hydra's report, as before.
"""

from __future__ import annotations

import functools
import os
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any, NoReturn

from hydra._internal.utils import run_and_report
from hydra.errors import ConfigCompositionException, MissingConfigException, OverrideParseException
from omegaconf.errors import MissingMandatoryValue, OmegaConfBaseException, ValidationError

from evsteer.common import DiskSpaceError, EnvSettingError, LockTimeoutError, LockUnsupportedError

USAGE_ERROR = 2  # the exit status of a usage mistake, as argparse gives
FULL_ERROR = "HYDRA_FULL_ERROR"


class UserError(Exception):
    """A mistake the user fixes in the config or the data; the message alone names the key or file, the problem
    and the fix, and the command lines print nothing else."""


COMPOSITION_ERRORS = (ConfigCompositionException, OverrideParseException)
# A full disk (the user frees it), a lock waited on past EVSTEER_LOCK_TIMEOUT_S, a file system without locks, an
# EVSTEER_* value of the wrong kind: the message names the folder, lock file or variable and the way out.
JOB_ERRORS = (
    UserError,
    ValidationError,
    MissingMandatoryValue,
    DiskSpaceError,
    LockTimeoutError,
    LockUnsupportedError,
    EnvSettingError,
)
_hydra_asked_to_raise = False  # set while reports_user_errors has set FULL_ERROR for Hydra, not the user


def traceback_wanted() -> bool:
    """Whether the user set ``HYDRA_FULL_ERROR=1`` (Hydra's test in ``run_and_report``)."""
    return os.environ.get(FULL_ERROR) == "1" and not _hydra_asked_to_raise


def _flat(text: str) -> str:
    return " ".join(text.split())


def _omegaconf_message(exc: OmegaConfBaseException) -> str:
    """OmegaConf's message without the lines of detail it adds (the key, the object type)."""
    return _flat((exc.msg or str(exc)).splitlines()[0])


def one_line(exc: BaseException) -> str:
    """The mistake in one line: the key or file, the problem and, where the message has it, the fix."""
    if isinstance(exc, MissingConfigException) and exc.options and exc.missing_cfg_file:
        group, _, option = exc.missing_cfg_file.rpartition("/")
        return f"{group}={option}: no such option; choose one of {', '.join(exc.options)}"
    if isinstance(exc, OmegaConfBaseException):
        message = _omegaconf_message(exc)
        return f"{exc.full_key}: {message}" if exc.full_key else message
    if isinstance(exc, OverrideParseException):
        return f"{exc.override}: {_flat(exc.message)}"
    if isinstance(exc.__cause__, OmegaConfBaseException):  # "Error merging override modality.window_ms=abc"
        return f"{_flat(str(exc))} ({_omegaconf_message(exc.__cause__)})"
    return _flat(str(exc))


def exit_with_one_line(exc: BaseException) -> NoReturn:
    """Print the mistake in one line and exit with ``USAGE_ERROR``."""
    sys.stderr.write(one_line(exc) + "\n")
    sys.stderr.flush()
    raise SystemExit(USAGE_ERROR) from None


@contextmanager
def user_errors_in_one_line() -> Iterator[None]:
    """Around a job's work: a mistake ends the process in one line, exit 2 (a ``SystemExit``, which Hydra's job
    runner lets through, so that it prints no line of its own), unless ``HYDRA_FULL_ERROR=1``."""
    try:
        yield
    except JOB_ERRORS as exc:
        if traceback_wanted():
            raise
        exit_with_one_line(exc)


def _reraise(exc: BaseException) -> NoReturn:
    raise exc


def reports_user_errors(hydra_main: Callable[[], Any]) -> Callable[[], Any]:
    """Around a ``@hydra.main`` function: the mistakes Hydra finds while it composes the config (``preset=huge``,
    ``modality.window_ms=abc``, a malformed override) in one line, exit 2; anything else reported by Hydra."""

    @functools.wraps(hydra_main)
    def cli() -> Any:
        global _hydra_asked_to_raise
        if traceback_wanted():
            return hydra_main()
        os.environ[FULL_ERROR], _hydra_asked_to_raise = "1", True  # Hydra raises instead of reporting
        try:
            return hydra_main()
        except (*COMPOSITION_ERRORS, *JOB_ERRORS) as exc:
            exit_with_one_line(exc)
        except Exception as exc:
            del os.environ[FULL_ERROR]
            run_and_report(functools.partial(_reraise, exc))  # Hydra's own report, exit 1
        finally:
            os.environ.pop(FULL_ERROR, None)
            _hydra_asked_to_raise = False

    return cli
