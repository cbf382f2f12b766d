"""Command-line commands contributed by granrom.core (registered via entry points).

Each subsystem keeps its commands in its own module next to its code, with a
``register(tree)`` function that adds them; this module only declares them (path, module, help),
so ``granrom --help`` imports none of them (:meth:`granrom.core.cli.CommandTree.lazy`).
``tests/core/test_cli.py`` checks that the declarations match what the modules register.
"""
from __future__ import annotations

from granrom.core.cli import CommandTree

GROUPS: tuple[tuple[tuple[str, ...], str], ...] = (
    (("bench",), "benchmarks that print tables and write JSON"),
    (("validate",), "validation suites that print expected/measured tables"),
    (("export",), "exports for other tools (ParaView, xarray)"),
    (("profiles",), "control profiles: built in, held out, from files (docs/profiles.md)"),
)

COMMANDS: tuple[tuple[tuple[str, ...], str, str], ...] = (
    (("validate", "dem"), "granrom.core.dem.commands",
     "DEM engine vs theory (Chung & Ooi 1-4, sliding, rolling, conservation)"),
    (("bench", "dem"), "granrom.core.dem.commands",
     "DEM particle-steps/s on a settled polydisperse bed and its collapse (optionally vs LAMMPS)"),
    (("simulate",), "granrom.core.scene.commands",
     "run a scene (pile, blade) with resolved DEM: snapshots to HDF5 and a summary"),
    (("bench", "cg"), "granrom.core.cg.commands",
     "time Heaviside/Gaussian coarse-graining on the pile and blade grids"),
    (("campaign",), "granrom.core.campaign.commands",
     "run a resumable training-data campaign of resolved DEM runs"),
    (("widen",), "granrom.core.rom.commands",
     "widen a one-column blade model to a wider blade (applied per column across it)"),
    (("train",), "granrom.core.rom.commands",
     "train the ridge velocity (and force) model from samples; write a model file and report"),
    (("bench", "predictor"), "granrom.core.rom.commands",
     "time one prediction of the pile- and blade-sized models (full, low-rank)"),
    (("bench", "rom"), "granrom.core.experiments.commands",
     "reduced / adaptive DEM against resolved DEM (paper Table 1) with errors"),
    (("export", "vtk"), "granrom.core.io.commands",
     "particles and walls (VTU), voxel fields (VTI) with .pvd time indexes, and fields as netCDF, "
     "from a run, state file or recording"),
    (("profiles", "list"), "granrom.core.profiles.commands", "list the built-in profiles"),
    (("profiles", "show"), "granrom.core.profiles.commands",
     "print a profile (built in, held out or a file) or write it to a file"),
)


def register(tree: CommandTree) -> None:
    tree.declare(GROUPS, COMMANDS)
