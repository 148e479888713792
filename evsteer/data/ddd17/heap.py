"""Find the cells of a vlen uint8 HDF5 dataset in the file's global heap, to read them in place.

h5py reads a vlen cell by copying it twice (HDF5 into a buffer of its own, h5py into a new array), with an
allocation per cell: 0.38-0.48 s of the 1.9-2.1 s that ``Recording.events()`` took for 60 M events (480 MB of
payload) on our 2-core VMs. The bytes already lie in the file: a cell on disk is a reference (length, global heap
collection address, object index) in the dataset's chunk, and the object sits in its collection (HDF5 file format
spec, "Global Heap"). Mapping the file and walking the collections gives views into the page cache instead, the
whole 60 M-event recording located in ~0.05 s. Anything unexpected (a contiguous or filtered dataset, other address
sizes, a reference or collection that does not check out) gives None, and the caller reads through h5py as before.
"""

from __future__ import annotations

import mmap

import h5py
import numpy as np
from numba import njit

REF_DTYPE = np.dtype([("length", "<u4"), ("address", "<u8"), ("index", "<u4")])  # one vlen cell in a chunk
_COLLECTION = np.frombuffer(b"GCOL\x01", np.uint8)  # signature and version 1, the only version of the format
_COLLECTION_HEADER = 16  # signature, version, 3 reserved bytes, collection size
_OBJECT_HEADER = 16  # object index (2), reference count (2), reserved (4), object size (8)


@njit(cache=True, nogil=True)
def _u64(buf: np.ndarray, i: int) -> int:
    value = 0
    for k in range(8):
        value |= np.int64(buf[i + k]) << (8 * k)
    return value


@njit(cache=True, nogil=True)
def _find(buf: np.ndarray, pos: int, end: int, index: int, length: int) -> int:
    """Offset of the data of object ``index`` of ``length`` bytes, walking a collection from ``pos``; -1 if absent."""
    while pos + _OBJECT_HEADER <= end:
        obj, size = np.int64(buf[pos]) | np.int64(buf[pos + 1]) << 8, _u64(buf, pos + 8)
        if obj == 0 or size < 0 or size > end - pos - _OBJECT_HEADER:  # the free space (always last), or damage
            return -1
        if obj == index:
            return pos + _OBJECT_HEADER if size == length else -1
        pos += _OBJECT_HEADER + (size + 7) // 8 * 8
    return -1


@njit(cache=True, nogil=True)
def _locate(buf: np.ndarray, signature: np.ndarray, address: np.ndarray, index: np.ndarray, length: np.ndarray):
    """Offsets in ``buf`` (the whole file) of the cells' data, and whether every non-empty cell was found."""
    offsets = np.zeros(len(address), np.int64)
    last_collection, last_pos = -1, 0  # objects of one collection tend to follow each other: resume the walk
    for i in range(len(address)):
        if length[i] == 0:
            continue
        a = address[i]
        if a < 0 or a + _COLLECTION_HEADER > len(buf):
            return offsets, False
        for k in range(len(signature)):
            if buf[a + k] != signature[k]:
                return offsets, False
        end = a + _u64(buf, a + 8)
        if end > len(buf) or end < a:
            return offsets, False
        found = -1
        if a == last_collection:
            found = _find(buf, last_pos, end, index[i], length[i])
        if found < 0:
            found = _find(buf, a + _COLLECTION_HEADER, end, index[i], length[i])
        if found < 0:
            return offsets, False
        offsets[i] = found
        last_collection, last_pos = a, found - _OBJECT_HEADER
    return offsets, True


class HeapCells:
    """Cells of one column of a chunked, unfiltered vlen uint8 dataset, as views of the mapped file."""

    def __init__(self, dataset: h5py.Dataset):
        self._dataset = dataset
        self._filename = dataset.file.filename
        self._base = dataset.file.id.get_create_plist().get_userblock()  # heap addresses are relative to it

    @staticmethod
    def usable(dataset: h5py.Dataset) -> bool:
        """Whether the dataset's layout is the one this reader knows (else read it through h5py)."""
        sizes = dataset.file.id.get_create_plist().get_sizes()  # (address, length) bytes, 8 and 8 by default
        plist = dataset.id.get_create_plist()
        return (
            dataset.chunks is not None
            and plist.get_nfilters() == 0
            and sizes == (8, 8)
            and dataset.file.driver == "sec2"
            and h5py.check_vlen_dtype(dataset.dtype) == np.dtype(np.uint8)
        )

    def _refs(self, start: int, stop: int, column: int) -> np.ndarray | None:
        """The on-disk references (REF_DTYPE) of cells [start, stop) of ``column``, or None."""
        rows, cols = self._dataset.chunks
        refs = []
        for row in range(start // rows * rows, stop, rows):
            try:
                mask, raw = self._dataset.id.read_direct_chunk((row, column // cols * cols))
            except (OSError, RuntimeError, ValueError):  # an unallocated or unreadable chunk
                return None
            if mask != 0 or len(raw) != rows * cols * REF_DTYPE.itemsize:
                return None
            refs.append(np.frombuffer(raw, REF_DTYPE).reshape(rows, cols)[:, column % cols])
        first = start // rows * rows
        return np.concatenate(refs)[start - first : stop - first]

    def lengths(self, start: int, stop: int, column: int) -> np.ndarray | None:
        """Byte lengths (int64) of cells [start, stop) of ``column`` from their references alone, or None."""
        ref = self._refs(start, stop, column)
        return None if ref is None else ref["length"].astype(np.int64)

    def read(self, start: int, stop: int, column: int) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """(the mapped file as uint8, offsets int64, lengths int64) of cells [start, stop) of ``column``, or None."""
        ref = self._refs(start, stop, column)
        if ref is None:
            return None
        try:
            with open(self._filename, "rb") as f:
                buf = np.frombuffer(mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ), np.uint8)
        except (OSError, ValueError):
            return None
        address = ref["address"].astype(np.int64) + self._base
        length = ref["length"].astype(np.int64)
        offsets, ok = _locate(buf, _COLLECTION, address, ref["index"].astype(np.int64), length)
        return (buf, offsets, length) if ok else None
