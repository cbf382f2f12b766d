"""Numba kernels of the reduced-order model (pure functions on arrays, ``nogil``, writing into
preallocated outputs): :mod:`.interp` (trilinear field interpolation, CFL advection, wall
projection), :mod:`.split` (the adaptive split and the reduced-set bookkeeping), :mod:`.predict`
(the runtime predictor's sums). Orchestration lives in :mod:`granrom.core.rom.reduced`,
:mod:`granrom.core.rom.adaptive` and :mod:`granrom.core.rom.predictor`."""
