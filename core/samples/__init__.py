"""Training samples (paper eq. 17): the sample set, its accumulation from snapshots, HDF5 files.

    from granrom.core.samples import SampleAccumulator, write_samples, read_samples, dataset_hash

:mod:`.sampleset` (the arrays and names), :mod:`.accumulate` (snapshots -> samples while a DEM
run goes), :mod:`.h5io` (files: write atomically, append, read lazily), :mod:`.hashing` (the
content hash for provenance). The file layout is in docs/dataset.md.
"""
from granrom.core.samples.accumulate import SampleAccumulator
from granrom.core.samples.h5io import (SampleReader, append_samples, iter_chunks, open_samples, read_samples,
                                       write_samples)
from granrom.core.samples.hashing import dataset_hash
from granrom.core.samples.sampleset import FIELDS, SampleSet

__all__ = ["FIELDS", "SampleAccumulator", "SampleReader", "SampleSet", "append_samples", "dataset_hash",
           "iter_chunks", "open_samples", "read_samples", "write_samples"]
