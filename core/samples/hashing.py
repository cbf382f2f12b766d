"""The content hash of a sample set, for provenance: one function for files and arrays."""
from __future__ import annotations

import hashlib
import json
import os
from typing import Iterable

import numpy as np

from granrom.core.samples.sampleset import DTYPES, FIELDS


def _digest(grid, control_names, force_names, n: int, pieces: Iterable[dict]) -> str:
    per_field = {name: hashlib.sha256() for name in FIELDS}
    for piece in pieces:
        for name in FIELDS:
            a = piece.get(name)
            if a is None:
                continue
            a = np.ascontiguousarray(a, dtype=np.dtype(DTYPES[name]).newbyteorder("<"))
            per_field[name].update(a.tobytes())
    top = hashlib.sha256()
    top.update(grid.to_json().encode())
    top.update(json.dumps([list(control_names), list(force_names)]).encode())
    top.update(str(int(n)).encode())
    for name in FIELDS:
        top.update(name.encode())
        top.update(per_field[name].digest())
    return "sha256:" + top.hexdigest()


def dataset_hash(source, chunk_size: int = 4096) -> str:
    """Content hash ``"sha256:<hex>"`` of samples: a sample file or directory (path), or samples
    in memory (anything with ``grid``, ``control_names``, ``force_names`` and the array fields
    ``P, U, T, J, F, run, t``, e.g. a :class:`~granrom.core.samples.sampleset.SampleSet`).

    Covers the grid JSON, control/force names, the sample count and every array field as read
    (little-endian, the file dtypes, run ids after the reader's collision shift), in order. The
    same samples give the same hash in a file or in memory; it does not depend on compression,
    chunking, or how the samples are split over files; it ignores attrs and per-run parameters.
    """
    if isinstance(source, (str, os.PathLike)):
        from granrom.core.samples.h5io import SampleReader

        reader = SampleReader(source)
        pieces = reader._iter_pieces(FIELDS, 0, len(reader), int(chunk_size))
        return _digest(reader.grid, reader.control_names, reader.force_names, len(reader), pieces)
    arrays = {name: getattr(source, name, None) for name in FIELDS}
    n = next((len(a) for a in arrays.values() if a is not None), 0)
    return _digest(source.grid, source.control_names, source.force_names, n, [arrays])
