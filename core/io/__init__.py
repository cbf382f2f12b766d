"""Exports of granrom files for other tools (ParaView, VisIt, xarray).

``granrom export vtk RUN.h5 --out DIR`` (:mod:`.commands`) reads a run (the snapshot file of
``granrom simulate --out``), a state file or a service recording (``granrom client drive
--out``) (:mod:`.inputs`) and writes, per frame, particles, walls and bodies as VTU and coarse-grained
fields as VTI image data (:mod:`.vtk`), each series with a ``.pvd`` time index, and the fields
of all frames as one CF netCDF file with coordinates (:mod:`.netcdf`); :mod:`.export` joins the
parts, :mod:`.walls` turns walls and plates into finite quads.

Writers are third-party libraries (meshio for VTU, pyevtk for VTI and PVD, h5netcdf for
netCDF), installed with the ``export`` extra: ``pip install 'granrom[export]'``.
Units are SI throughout (docs/units.md).
"""
