"""The ridge model file (HDF5, schema versions 1 and 2): data classes, atomic writer and validating reader.

The schema is documented in docs/model-file.md. In short::

    /                 attrs: schema_version, format, scene, alpha, train_r2, test_r2,
                             test_velocity_error, v0, control_names, control_units, add_constant,
                             occupancy_threshold, n_voxels, n_controls, has_force, created,
                             granrom_version (+ force_alpha, train_force_r2, test_force_r2,
                             force_names, force_units when has_force)
    /grid             attrs: origin, extent, shape, frame            (granrom.core.grid.GridSpec)
    /velocity         intercept (3 nv,) f8, [coef (3 nv, p) f4], [lowrank/{left (3 nv, r), right (r, p)} f4,
                      lowrank/intercept (3 nv,) f8], sweep/{alphas, train_r2, test_r2, ...}; attrs: scores
    /force            (optional) the same for the force head, t = nf
    /envelope         control_min, control_max (nj,), occupancy_frequency (nv,); attrs occupied_* stats
    /provenance       attrs (scene spec JSON, scale, seed, dataset hash, counts, versions, date, ...),
                      train_runs, test_runs

with p = nv * nj' features (nj' = nj + 1 with the constant entry) in the voxel-major order of
:class:`granrom.core.rom.features.OccupancyControlFeatures`, and velocity outputs in the flat
order ``3 * voxel + component`` (the C-order flatten of the (nv, 3) field).

Schema version 2 is version 1 plus the fill features: a root attribute ``fill_density`` (kg/m^3,
> 0) and p = 2 nv nj' (the occupancy block, then the fill-fraction block). A model without fill
features is written as version 1, byte for byte as before.

:func:`load_model` checks everything it reads and raises :class:`ModelFileError` naming the
problem; :func:`save_model` writes to a temporary file in the target folder and renames it.
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from granrom.core.fileio import atomic_path
from granrom.core.grid import GridSpec

__all__ = ["SCHEMA_VERSION", "FILL_SCHEMA_VERSION", "READ_SCHEMA_VERSIONS", "FORMAT", "ModelFileError",
           "LinearHead", "Envelope", "RomModel", "save_model", "load_model", "read_model_attrs"]

SCHEMA_VERSION = 1
"""The schema of a model with the paper's features only."""
FILL_SCHEMA_VERSION = 2
"""The schema of a model with fill features (root attribute ``fill_density``)."""
READ_SCHEMA_VERSIONS = (SCHEMA_VERSION, FILL_SCHEMA_VERSION)
FORMAT = "granrom-ridge-model"


class ModelFileError(ValueError):
    """A model file is missing, unreadable, of another schema, inconsistent or mismatched."""


@dataclass
class LinearHead:
    """One linear output head ``y = intercept + coef @ x`` (velocity or force).

    Attributes:
        intercept: (t,) float64, the full model's intercept (sklearn ``Ridge.intercept_``).
        coef: (t, p) float32 or None (a compact file keeps only the low-rank form).
        alpha: ridge penalty of the exported fit.
        lowrank_left: (t, r) float32, ``U_r * S_r`` of the truncated SVD of coef, or None.
        lowrank_right: (r, p) float32, ``V_r^T``, or None.
        lowrank_intercept: (t,) float64, intercept that keeps the training-mean prediction of the
            truncated form (``intercept + (coef - L R) @ x_mean``), or None.
        scores: float (or small float array) scores, e.g. ``train_r2``, ``test_r2``.
        sweep: per-alpha arrays of the penalty sweep (``alphas``, ``train_r2``, ``test_r2``, ...).
    """

    intercept: np.ndarray
    coef: np.ndarray | None
    alpha: float
    lowrank_left: np.ndarray | None = None
    lowrank_right: np.ndarray | None = None
    lowrank_intercept: np.ndarray | None = None
    scores: dict[str, Any] = field(default_factory=dict)
    sweep: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def n_outputs(self) -> int:
        return int(self.intercept.shape[0])

    @property
    def rank(self) -> int | None:
        return None if self.lowrank_left is None else int(self.lowrank_left.shape[1])


@dataclass
class Envelope:
    """The training envelope: control ranges and occupancy statistics of the training samples.

    Attributes:
        control_min, control_max: (nj,) float64, per control, in its unit.
        occupancy_frequency: (nv,) float32 in [0, 1], fraction of training samples in which each
            voxel was occupied (0: never seen occupied; its coefficients are zero).
        occupied_min, occupied_mean, occupied_max: occupied voxels per training sample.
    """

    control_min: np.ndarray
    control_max: np.ndarray
    occupancy_frequency: np.ndarray
    occupied_min: float = 0.0
    occupied_mean: float = 0.0
    occupied_max: float = 0.0


@dataclass
class RomModel:
    """Everything a model file holds (see module docstring and docs/model-file.md)."""

    scene: str
    grid: GridSpec
    control_names: list[str]
    control_units: list[str]
    add_constant: bool
    occupancy_threshold: float
    v0: float
    velocity: LinearHead
    envelope: Envelope
    force: LinearHead | None = None
    force_names: list[str] = field(default_factory=list)
    force_units: list[str] = field(default_factory=list)
    provenance: dict[str, Any] = field(default_factory=dict)
    schema_version: int = SCHEMA_VERSION
    path: str | None = None
    fill_density: float = 0.0
    """rho_f of the fill features, kg/m^3 (0: none; :mod:`granrom.core.rom.features`)."""

    def __post_init__(self) -> None:
        if self.fill_density > 0 and self.schema_version == SCHEMA_VERSION:
            self.schema_version = FILL_SCHEMA_VERSION

    @property
    def n_voxels(self) -> int:
        return self.grid.n_voxels

    @property
    def n_controls(self) -> int:
        return len(self.control_names)

    @property
    def n_columns_per_voxel(self) -> int:
        return self.n_controls + (1 if self.add_constant else 0)

    @property
    def n_blocks(self) -> int:
        """Feature blocks: 1 (occupancy), 2 with the fill features."""
        return 2 if self.fill_density > 0 else 1

    @property
    def n_features(self) -> int:
        return self.n_blocks * self.n_voxels * self.n_columns_per_voxel

    def root_attrs(self) -> dict[str, Any]:
        """The root attributes that tooling reads without loading arrays."""
        v = self.velocity.scores
        a: dict[str, Any] = dict(
            schema_version=int(self.schema_version), format=FORMAT, scene=self.scene,
            alpha=float(self.velocity.alpha), train_r2=float(v["train_r2"]), test_r2=float(v["test_r2"]),
            test_velocity_error=float(v["test_velocity_error"]), v0=float(self.v0),
            control_names=list(self.control_names), control_units=list(self.control_units),
            add_constant=bool(self.add_constant), occupancy_threshold=float(self.occupancy_threshold),
            n_voxels=int(self.n_voxels), n_controls=int(self.n_controls), has_force=self.force is not None,
            created=str(self.provenance.get("created", "")),
            granrom_version=str(self.provenance.get("granrom_version", "")),
        )
        if self.fill_density > 0:
            a["fill_density"] = float(self.fill_density)
        if self.force is not None:
            a.update(force_alpha=float(self.force.alpha), train_force_r2=float(self.force.scores["train_r2"]),
                     test_force_r2=float(self.force.scores["test_r2"]), force_names=list(self.force_names),
                     force_units=list(self.force_units))
        return a


# ---------------------------------------------------------------------------------------- write
def _attr_value(v: Any) -> Any:
    if isinstance(v, (list, tuple)) and all(isinstance(s, str) for s in v):
        return np.asarray(v, dtype=h5py.string_dtype())
    if isinstance(v, dict):
        return json.dumps(v, sort_keys=True)
    if v is None:
        return ""
    return v


def _write_head(g: h5py.Group, head: LinearHead) -> None:
    comp = dict(compression="gzip", compression_opts=4, shuffle=True)
    g.attrs["alpha"] = float(head.alpha)
    for k, v in head.scores.items():
        g.attrs[k] = np.asarray(v, dtype=np.float64) if np.ndim(v) else float(v)
    g.create_dataset("intercept", data=np.asarray(head.intercept, dtype=np.float64))
    if head.coef is not None:
        g.create_dataset("coef", data=np.asarray(head.coef, dtype=np.float32), chunks=True, **comp)
    if head.lowrank_left is not None:
        lr = g.create_group("lowrank")
        lr.create_dataset("left", data=np.asarray(head.lowrank_left, dtype=np.float32), **comp)
        lr.create_dataset("right", data=np.asarray(head.lowrank_right, dtype=np.float32), **comp)
        lr.create_dataset("intercept", data=np.asarray(head.lowrank_intercept, dtype=np.float64))
    if head.sweep:
        sw = g.create_group("sweep")
        for k, v in head.sweep.items():
            sw.create_dataset(k, data=np.asarray(v, dtype=np.float64))


def save_model(path: str | os.PathLike, model: RomModel) -> Path:
    """Write ``model`` to ``path`` atomically (:func:`granrom.core.fileio.atomic_path`).

    The model is validated first (the same checks as :func:`load_model`), so a bad model never
    reaches the disk. Returns the path.
    """
    path = Path(path)
    _validate(model, where=str(path))
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as f:
            for k, v in model.root_attrs().items():
                f.attrs[k] = _attr_value(v)
            g = f.create_group("grid")
            for k, v in model.grid.to_dict().items():
                g.attrs[k] = v
            _write_head(f.create_group("velocity"), model.velocity)
            if model.force is not None:
                fg = f.create_group("force")
                _write_head(fg, model.force)
                fg.attrs["names"] = _attr_value(list(model.force_names))
                fg.attrs["units"] = _attr_value(list(model.force_units))
            e = f.create_group("envelope")
            e.create_dataset("control_min", data=np.asarray(model.envelope.control_min, dtype=np.float64))
            e.create_dataset("control_max", data=np.asarray(model.envelope.control_max, dtype=np.float64))
            e.create_dataset("occupancy_frequency",
                             data=np.asarray(model.envelope.occupancy_frequency, dtype=np.float32))
            for k in ("occupied_min", "occupied_mean", "occupied_max"):
                e.attrs[k] = float(getattr(model.envelope, k))
            p = f.create_group("provenance")
            for k, v in model.provenance.items():
                if isinstance(v, np.ndarray):
                    p.create_dataset(k, data=v)
                else:
                    p.attrs[k] = _attr_value(v)
    return path


# ----------------------------------------------------------------------------------------- read
def _s(v: Any) -> str:
    return v.decode() if isinstance(v, bytes) else str(v)


def _strlist(v: Any) -> list[str]:
    arr = np.atleast_1d(np.asarray(v, dtype=object))
    return [_s(x) for x in arr]


def _need_attr(obj: h5py.HLObject, key: str, where: str) -> Any:
    if key not in obj.attrs:
        raise ModelFileError(f"{where}: missing attribute '{obj.name.rstrip('/')}/@{key}'"
                             if obj.name != "/" else f"{where}: missing root attribute '{key}'")
    return obj.attrs[key]


MAX_OBJECTS = 64
"""Most groups + datasets a model file may hold (a granrom model has about 20)."""
MAX_ATTRS_PER_OBJECT = 64
"""Most attributes on one group or dataset (the provenance group has about 25)."""
MAX_ATTR_BYTES = 64 * 1024
"""Largest attribute value (bytes of its data or text; the scene spec JSON is about 2 KB)."""


def _attr_nbytes(v: Any) -> int:
    if isinstance(v, (bytes, str)):
        return len(v)
    a = np.asarray(v)
    if a.dtype.kind == "O":
        return sum(len(x) if isinstance(x, (bytes, str)) else 8 for x in a.ravel())
    return int(a.nbytes)


def check_structure(f: h5py.File, where: str) -> None:
    """Refuse what a model file must not carry, before anything else is read: links to other
    files (external links, soft links), datasets whose data live elsewhere (external storage,
    virtual datasets), and more objects or attributes (count or size) than a model needs.

    A model is one self-contained file: its sha256 pins everything the server reads.
    """
    objects: list[tuple[str, h5py.HLObject]] = [("/", f)]

    def visit(group: h5py.Group, prefix: str) -> None:
        for name in group.keys():
            full = f"{prefix}{name}"
            link = group.get(name, getlink=True)
            if isinstance(link, h5py.ExternalLink):
                raise ModelFileError(f"{where}: /{full} is an external link to {link.filename}:{link.path}; "
                                     "model files must be self-contained")
            if isinstance(link, h5py.SoftLink):
                raise ModelFileError(f"{where}: /{full} is a soft link to {link.path}; model files hold no links")
            obj = group[name]
            objects.append((full, obj))
            if len(objects) > MAX_OBJECTS:
                raise ModelFileError(f"{where}: more than {MAX_OBJECTS} groups and datasets")
            if isinstance(obj, h5py.Dataset):
                if obj.is_virtual:
                    raise ModelFileError(f"{where}: /{full} is a virtual dataset (its data live in other files)")
                if obj.external:
                    raise ModelFileError(f"{where}: /{full} stores its data in external files {obj.external}")
            elif isinstance(obj, h5py.Group):
                visit(obj, full + "/")

    visit(f, "")
    for name, obj in objects:
        n = len(obj.attrs)
        if n > MAX_ATTRS_PER_OBJECT:
            raise ModelFileError(f"{where}: {name} has {n} attributes (at most {MAX_ATTRS_PER_OBJECT})")
        for k in obj.attrs:
            if len(k) > 256:
                raise ModelFileError(f"{where}: {name} has an attribute name of {len(k)} characters")
            size = obj.attrs.get_id(k).get_storage_size()
            if size > MAX_ATTR_BYTES or _attr_nbytes(obj.attrs[k]) > MAX_ATTR_BYTES:
                raise ModelFileError(f"{where}: attribute {name.rstrip('/')}/@{k} is larger than "
                                     f"{MAX_ATTR_BYTES} bytes")


MAX_ARRAY_BYTES = 4 << 30
"""Largest array the loader reads (bytes, after decompression): a tiny gzip-compressed file can
declare a huge dataset, so shapes and sizes are checked from the metadata before any read."""


def _need_ds(g: h5py.Group, key: str, where: str, shape: tuple | None = None) -> np.ndarray:
    """Read dataset ``g/key``; ``shape`` (entries may be None = any) is checked *before* reading."""
    if key not in g or not isinstance(g[key], h5py.Dataset):
        raise ModelFileError(f"{where}: missing dataset '{g.name.rstrip('/')}/{key}'")
    ds = g[key]
    name = f"{g.name.strip('/')}/{key}"
    if shape is not None and (len(ds.shape) != len(shape)
                              or any(e is not None and e != d for e, d in zip(shape, ds.shape))):
        want = tuple("*" if e is None else e for e in shape)
        raise ModelFileError(f"{where}: {name} has shape {ds.shape}, expected {want}")
    nbytes = int(np.prod(ds.shape, dtype=np.float64)) * ds.dtype.itemsize if ds.shape else ds.dtype.itemsize
    if nbytes > MAX_ARRAY_BYTES:
        raise ModelFileError(f"{where}: {name} of shape {ds.shape} would need {nbytes} bytes, more than the "
                             f"loader's limit of {MAX_ARRAY_BYTES} bytes")
    try:
        return g[key][()]
    except OSError as exc:  # a chunk cut off by truncation, a broken filter
        raise ModelFileError(f"{where}: dataset '{g.name}/{key}' is unreadable (corrupt or truncated): {exc}") from exc


def _opt_ds(g: h5py.Group, key: str, where: str, shape: tuple | None = None) -> np.ndarray | None:
    return _need_ds(g, key, where, shape) if key in g else None


def _read_head(g: h5py.Group, where: str, t: int | None = None, p: int | None = None) -> LinearHead:
    """One head; with ``t`` outputs and ``p`` features the shapes are checked before reading."""
    alpha = float(_need_attr(g, "alpha", where))
    scores = {k: (np.asarray(v, dtype=np.float64) if np.ndim(v) else float(v))
              for k, v in g.attrs.items() if k != "alpha" and np.asarray(v).dtype.kind in "fiu"}
    lr = g["lowrank"] if "lowrank" in g else None
    sweep = {}
    if "sweep" in g:
        sweep = {k: np.asarray(_need_ds(g["sweep"], k, where, (None,)), dtype=np.float64) for k in g["sweep"]}
    left = right = None
    if lr is not None:
        left = _need_ds(lr, "left", where, (t, None))
        if left.ndim == 2 and t is not None and p is not None and left.shape[1] > min(t, p):
            raise ModelFileError(f"{where}: {g.name.strip('/')}/lowrank rank {left.shape[1]} exceeds min(t, p) = "
                                 f"{min(t, p)}")
        right = _need_ds(lr, "right", where, (left.shape[1] if left.ndim == 2 else None, p))
    return LinearHead(
        intercept=_need_ds(g, "intercept", where, (t,)), coef=_opt_ds(g, "coef", where, (t, p)), alpha=alpha,
        lowrank_left=left, lowrank_right=right,
        lowrank_intercept=None if lr is None else _need_ds(lr, "intercept", where, (t,)),
        scores=scores, sweep=sweep)


def read_model_attrs(path: str | os.PathLike) -> dict[str, Any]:
    """The root attributes of a model file (cheap; no arrays, no validation beyond readability)."""
    path = Path(path)
    try:
        with h5py.File(path, "r") as f:
            return {k: (_strlist(v) if isinstance(v, np.ndarray) and v.dtype.kind in "OSU" else
                        (_s(v) if isinstance(v, (bytes, str)) else v.item() if hasattr(v, "item") else v))
                    for k, v in f.attrs.items()}
    except OSError as exc:
        raise ModelFileError(f"{path}: not a readable HDF5 model file ({exc})") from exc


def read_model_scale(path: str | os.PathLike) -> float | None:
    """The scene scale a model file was trained for (its provenance ``scale``, else the scale in
    its provenance ``scene_spec``), or None when the file records neither (cheap: no arrays)."""
    path = Path(path)
    try:
        with h5py.File(path, "r") as f:
            prov = f["provenance"].attrs if "provenance" in f else {}
            v = prov.get("scale")
            if v is not None and np.isfinite(float(v)):
                return float(v)
            raw = prov.get("scene_spec")
            if raw is not None:
                data = json.loads(_s(raw))
                if isinstance(data, dict) and data.get("scale") is not None:
                    return float(data["scale"])
    except (OSError, ValueError, TypeError) as exc:
        raise ModelFileError(f"{path}: not a readable HDF5 model file ({exc})") from exc
    return None


def load_model(path: str | os.PathLike, expect_scene: str | None = None,
               expect_grid: GridSpec | None = None) -> RomModel:
    """Read and validate a model file.

    Args:
        path: the .h5 file.
        expect_scene: refuse a model trained for another scene.
        expect_grid: refuse a model on another voxel grid (shape, extent, origin, frame).

    Raises:
        ModelFileError: naming what is wrong (missing, unreadable or truncated file, wrong
            schema version, missing dataset/attribute, wrong shape or dtype, non-finite values,
            inconsistent metadata, or a scene/grid mismatch).
    """
    path = Path(path)
    where = str(path)
    if not path.is_file():
        raise ModelFileError(f"{where}: model file not found")
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise ModelFileError(f"{where}: not a readable HDF5 file (truncated or corrupt?): {exc}") from exc
    try:
        with f:
            check_structure(f, where)
            fmt = _s(f.attrs.get("format", ""))
            if fmt != FORMAT:
                raise ModelFileError(f"{where}: not a granrom model file (root attribute format={fmt!r}, "
                                     f"expected {FORMAT!r})")
            ver = _need_attr(f, "schema_version", where)
            if not np.issubdtype(np.asarray(ver).dtype, np.integer) or int(ver) not in READ_SCHEMA_VERSIONS:
                shown = ver.item() if hasattr(ver, "item") else ver
                raise ModelFileError(f"{where}: unsupported schema_version {shown!r}; this granrom reads "
                                     f"versions {', '.join(map(str, READ_SCHEMA_VERSIONS))}")
            fill_density = 0.0
            if int(ver) >= FILL_SCHEMA_VERSION:
                fd = _need_attr(f, "fill_density", where)
                try:
                    fill_density = float(fd)
                except (TypeError, ValueError) as exc:
                    raise ModelFileError(f"{where}: fill_density must be a number, got {fd!r}") from exc
                if not (np.isfinite(fill_density) and fill_density > 0):
                    raise ModelFileError(f"{where}: fill_density must be finite and > 0 kg/m^3, got {fill_density!r}")
            elif "fill_density" in f.attrs:
                raise ModelFileError(f"{where}: fill_density is set but schema_version is {int(ver)} "
                                     f"(fill features need version {FILL_SCHEMA_VERSION})")
            for key in ("scene", "alpha", "train_r2", "test_r2", "test_velocity_error", "control_names",
                        "control_units", "add_constant", "occupancy_threshold", "v0", "has_force"):
                _need_attr(f, key, where)
            if "grid" not in f:
                raise ModelFileError(f"{where}: missing group '/grid'")
            g = f["grid"]
            try:
                grid = GridSpec(origin=tuple(_need_attr(g, "origin", where)),
                                extent=tuple(_need_attr(g, "extent", where)),
                                shape=tuple(int(v) for v in _need_attr(g, "shape", where)),
                                frame=_s(_need_attr(g, "frame", where)))
            except (TypeError, ValueError) as exc:
                if isinstance(exc, ModelFileError):
                    raise
                raise ModelFileError(f"{where}: invalid grid: {exc}") from exc
            for grp in ("velocity", "envelope", "provenance"):
                if grp not in f:
                    raise ModelFileError(f"{where}: missing group '/{grp}'")
            nv = grid.n_voxels
            nj = len(_strlist(f.attrs["control_names"]))
            p = (2 if fill_density > 0 else 1) * nv * (nj + (1 if bool(f.attrs["add_constant"]) else 0))
            velocity = _read_head(f["velocity"], where, 3 * nv, p)
            has_force = bool(f.attrs["has_force"])
            force, fnames, funits = None, [], []
            if has_force:
                if "force" not in f:
                    raise ModelFileError(f"{where}: has_force is true but group '/force' is missing")
                fnames = _strlist(_need_attr(f["force"], "names", where))
                funits = _strlist(_need_attr(f["force"], "units", where))
                force = _read_head(f["force"], where, len(fnames), p)
            e = f["envelope"]
            env = Envelope(control_min=_need_ds(e, "control_min", where, (nj,)),
                           control_max=_need_ds(e, "control_max", where, (nj,)),
                           occupancy_frequency=_need_ds(e, "occupancy_frequency", where, (nv,)),
                           **{k: float(e.attrs.get(k, 0.0)) for k in ("occupied_min", "occupied_mean",
                                                                       "occupied_max")})
            prov: dict[str, Any] = {}
            for k, v in f["provenance"].attrs.items():
                prov[k] = _s(v) if isinstance(v, (bytes, str)) else (v.item() if np.ndim(v) == 0 and hasattr(v, "item") else v)
            for k in f["provenance"]:
                if not isinstance(f["provenance"][k], h5py.Dataset):
                    raise ModelFileError(f"{where}: /provenance/{k} must be a dataset")
                prov[k] = _need_ds(f["provenance"], k, where)
            model = RomModel(
                scene=_s(f.attrs["scene"]), grid=grid, control_names=_strlist(f.attrs["control_names"]),
                control_units=_strlist(f.attrs["control_units"]), add_constant=bool(f.attrs["add_constant"]),
                occupancy_threshold=float(f.attrs["occupancy_threshold"]), v0=float(f.attrs["v0"]),
                velocity=velocity, envelope=env, force=force, force_names=fnames, force_units=funits,
                provenance=prov, schema_version=int(ver), path=str(path), fill_density=fill_density)
            # Root copies of the scores must agree with the head's.
            for key, val in (("alpha", velocity.alpha), ("test_r2", velocity.scores.get("test_r2"))):
                if val is None or not np.isclose(float(f.attrs[key]), float(val)):
                    raise ModelFileError(f"{where}: root attribute '{key}'={f.attrs[key]!r} disagrees with "
                                         f"/velocity ({val!r})")
    except ModelFileError:
        raise
    except (OSError, KeyError, TypeError, ValueError, RuntimeError) as exc:
        # h5py raises ValueError/RuntimeError for some corrupt metadata (e.g. a damaged datatype)
        raise ModelFileError(f"{where}: unreadable model file (corrupt or truncated?): {exc}") from exc
    _validate(model, where)
    if expect_scene is not None and model.scene != expect_scene:
        raise ModelFileError(f"{where}: model is for scene {model.scene!r}, expected {expect_scene!r}")
    if expect_grid is not None and model.grid != expect_grid:
        raise ModelFileError(f"{where}: model grid {model.grid.to_dict()} does not match the expected grid "
                             f"{expect_grid.to_dict()}")
    return model


# ------------------------------------------------------------------------------------- validate
def _check_array(where: str, name: str, a: np.ndarray | None, shape: tuple[int, ...],
                 kinds: tuple[type, ...]) -> None:
    if a is None:
        raise ModelFileError(f"{where}: missing {name}")
    a = np.asarray(a)
    if a.shape != shape:
        raise ModelFileError(f"{where}: {name} has shape {a.shape}, expected {shape}")
    if a.dtype.type not in kinds:
        raise ModelFileError(f"{where}: {name} has dtype {a.dtype}, expected {' or '.join(np.dtype(k).name for k in kinds)}")
    if not np.all(np.isfinite(a)):
        raise ModelFileError(f"{where}: {name} contains {int(np.sum(~np.isfinite(a)))} non-finite value(s)")


def _validate_head(where: str, label: str, head: LinearHead, t: int, p: int) -> None:
    if not (np.isfinite(head.alpha) and head.alpha > 0):
        raise ModelFileError(f"{where}: {label} alpha must be finite and > 0, got {head.alpha!r}")
    f32, f64 = (np.float32,), (np.float64, np.float32)
    _check_array(where, f"{label}/intercept", head.intercept, (t,), f64)
    if head.coef is None and head.lowrank_left is None:
        raise ModelFileError(f"{where}: {label} has neither 'coef' nor 'lowrank' coefficients")
    if head.coef is not None:
        _check_array(where, f"{label}/coef", head.coef, (t, p), f32)
    if head.lowrank_left is not None or head.lowrank_right is not None:
        if head.lowrank_left is None or head.lowrank_right is None or np.ndim(head.lowrank_left) != 2:
            raise ModelFileError(f"{where}: {label}/lowrank needs 2-D 'left' and 'right'")
        r = int(np.shape(head.lowrank_left)[1])
        if r < 1:
            raise ModelFileError(f"{where}: {label}/lowrank rank must be >= 1")
        _check_array(where, f"{label}/lowrank/left", head.lowrank_left, (t, r), f32)
        _check_array(where, f"{label}/lowrank/right", head.lowrank_right, (r, p), f32)
        _check_array(where, f"{label}/lowrank/intercept", head.lowrank_intercept, (t,), f64)
    for k in ("train_r2", "test_r2"):
        if k not in head.scores:
            raise ModelFileError(f"{where}: {label} is missing score '{k}'")
        if not np.all(np.isfinite(head.scores[k])):
            raise ModelFileError(f"{where}: {label} score '{k}' is not finite")


def _validate(model: RomModel, where: str) -> None:
    """Consistency checks shared by save and load; raises ModelFileError."""
    if model.schema_version not in READ_SCHEMA_VERSIONS:
        raise ModelFileError(f"{where}: unsupported schema_version {model.schema_version}")
    if not (np.isfinite(model.fill_density) and model.fill_density >= 0):
        raise ModelFileError(f"{where}: fill_density must be finite and >= 0 kg/m^3, got {model.fill_density!r}")
    if (model.fill_density > 0) != (model.schema_version >= FILL_SCHEMA_VERSION):
        raise ModelFileError(f"{where}: schema_version {model.schema_version} with fill_density "
                             f"{model.fill_density} (fill features are schema version {FILL_SCHEMA_VERSION})")
    if not isinstance(model.scene, str) or not model.scene:
        raise ModelFileError(f"{where}: scene must be a non-empty string")
    nv, nj = model.n_voxels, model.n_controls
    if len(model.control_units) != nj:
        raise ModelFileError(f"{where}: {nj} control_names but {len(model.control_units)} control_units")
    if len(set(model.control_names)) != nj:
        raise ModelFileError(f"{where}: control_names are not unique: {model.control_names}")
    if model.n_columns_per_voxel < 1:
        raise ModelFileError(f"{where}: no controls and no constant entry: the model has no features")
    if not (np.isfinite(model.occupancy_threshold) and model.occupancy_threshold >= 0):
        raise ModelFileError(f"{where}: occupancy_threshold must be finite and >= 0, got {model.occupancy_threshold}")
    if not (np.isfinite(model.v0) and model.v0 > 0):
        raise ModelFileError(f"{where}: v0 must be finite and > 0, got {model.v0}")
    p = model.n_features
    _validate_head(where, "velocity", model.velocity, 3 * nv, p)
    if "test_velocity_error" not in model.velocity.scores:
        raise ModelFileError(f"{where}: velocity is missing score 'test_velocity_error'")
    if model.force is not None:
        nf = len(model.force_names)
        if nf < 1 or len(model.force_units) != nf:
            raise ModelFileError(f"{where}: force head needs force_names and force_units of equal, non-zero "
                                 f"length (got {len(model.force_names)} and {len(model.force_units)})")
        _validate_head(where, "force", model.force, nf, p)
    env = model.envelope
    _check_array(where, "envelope/control_min", env.control_min, (nj,), (np.float64, np.float32))
    _check_array(where, "envelope/control_max", env.control_max, (nj,), (np.float64, np.float32))
    if np.any(np.asarray(env.control_min) > np.asarray(env.control_max)):
        raise ModelFileError(f"{where}: envelope control_min > control_max for some control")
    _check_array(where, "envelope/occupancy_frequency", env.occupancy_frequency, (nv,), (np.float32, np.float64))
    of = np.asarray(env.occupancy_frequency)
    if np.any(of < 0) or np.any(of > 1):
        raise ModelFileError(f"{where}: envelope/occupancy_frequency must lie in [0, 1]")
