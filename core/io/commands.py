"""``granrom export vtk``: runs, state files and recordings to ParaView (VTU/VTI/PVD) and netCDF."""
from __future__ import annotations

import argparse

from granrom.core.cli import CommandTree


def _configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("input", metavar="RUN.h5", help="a run (granrom simulate --out), a state file, or a "
                   "recording (granrom client drive --out)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (created; files in it are replaced)")
    p.add_argument("--fields", choices=("both", "vti", "netcdf", "none"), default="both",
                   help="voxel fields as VTI image data, one netCDF file, both (default) or none")
    p.add_argument("--every", type=int, default=1, metavar="K", help="export every K-th frame (default 1)")
    p.add_argument("--method", choices=("heaviside", "gaussian"), default="heaviside",
                   help="coarse-graining of run particles onto the scene's grid (default heaviside)")
    p.add_argument("--spec", help="scene spec (pile, blade or a .json/.toml file) when the file holds none "
                   "or to override it (walls and grid)")
    p.add_argument("--scale", type=float, default=None, help="scale for --spec")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _handle(args: argparse.Namespace) -> int:
    from granrom.core.io.export import export

    spec = None
    if args.spec:
        from granrom.core.scene.spec import load_scene_spec

        spec = load_scene_spec(args.spec, scale=args.scale)
    elif args.scale is not None:
        raise ValueError("--scale needs --spec")
    res = export(args.input, args.out, spec=spec, fields=args.fields, every=args.every, method=args.method,
                 progress=not args.no_progress)
    print(res.summary())
    return 0


def register(tree: CommandTree) -> None:
    tree.group("export", help="exports for other tools (ParaView, xarray)")
    tree.add("export", "vtk", help="particles and walls (VTU), voxel fields (VTI) with .pvd time indexes, and "
             "fields as netCDF, from a run, state file or recording", configure=_configure, handler=_handle)
