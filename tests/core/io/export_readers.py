"""Readers for the files pyevtk writes that meshio and xarray do not read (VTI, PVD), kept to
the few lines the checks need; VTU goes through meshio and netCDF through xarray."""
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

_TYPES = {"Float32": "<f4", "Float64": "<f8", "UInt8": "u1", "Int32": "<i4", "Int64": "<i8"}


def read_pvd(path) -> list[tuple[Path, float]]:
    """(file, time s) entries of a .pvd, files resolved against its folder."""
    root = ET.parse(path).getroot()
    assert root.get("type") == "Collection"
    return [(Path(path).parent / d.get("file"), float(d.get("timestep"))) for d in root.iter("DataSet")]


def read_vti(path) -> dict:
    """origin, spacing, shape (cells) and cell arrays of a pyevtk VTI file (raw appended data,
    UInt64 block headers); arrays come back in granrom's (nx, ny, nz[, 3]) C order."""
    raw = Path(path).read_bytes()
    head, _, tail = raw.partition(b"<AppendedData encoding=\"raw\">")
    data = tail[tail.index(b"_") + 1:]
    root = ET.fromstring(head.decode() + "</VTKFile>")
    assert root.get("header_type") == "UInt64" and root.get("byte_order") == "LittleEndian"
    img = root.find("ImageData")
    ext = [int(v) for v in img.get("WholeExtent").split()]
    shape = (ext[1] - ext[0], ext[3] - ext[2], ext[5] - ext[4])
    out = {"origin": np.array(img.get("Origin").split(), float), "spacing": np.array(img.get("Spacing").split(), float),
           "shape": shape, "arrays": {}}
    for da in img.iter("DataArray"):
        off = int(da.get("offset"))
        nbytes = int(np.frombuffer(data[off:off + 8], "<u8")[0])
        a = np.frombuffer(data[off + 8:off + 8 + nbytes], _TYPES[da.get("type")])
        nc = int(da.get("NumberOfComponents", "1"))
        # VTK order: x fastest (Fortran order over (nx, ny, nz)), components interleaved
        a = np.stack([a.reshape(-1, nc)[:, c].reshape(shape, order="F") for c in range(nc)], axis=-1)
        out["arrays"][da.get("Name")] = a[..., 0] if nc == 1 else a
    return out
