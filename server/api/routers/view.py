"""Live view: ``GET /view`` (a self-contained HTML page, no external assets) and ``WS /view/ws``
(frames as JSON).

The WebSocket sends one frame every ``1/hz`` s (default 10 Hz, ``?hz=`` from 1 to 60; the page
asks for 10) read from the loop's latest outputs (``Loop.last_outputs``; a reference read, the
loop thread is never waited on). ``?particles=`` caps the particle sample (default 2000, at most
5000; 0: none). Lengths in m, velocities in m/s, forces in N, world frame::

    {"tick", "sim_time", "scene", "mode", "lockstep", "paused",
     "extrapolating",                                  # the predictor's strict flag (FLAG_EXTRAPOLATING)
     "envelope": {"outside", "at_rest", "controls": [{name, value, min, max, unit}],
                  "unseen_voxels", "occupied", "message"},   # the page's warning (viewdata.envelope_report)
     "grid": {"nx", "nz", "x0", "z0", "dx", "dz", "y"},    # x-z slice at the middle y (y: its centre)
     "surface": [nx] m (mean over y, per column),
     "u": [[nz] * nx], "w": [[nz] * nx] m/s (x and z velocity in the slice),
     "occ": [[nz] * nx] 0/1,
     "force": [fx, fy, fz] N or null, "force_names": [...],
     "controls": [{name, value, unit, model, min, max}],   # applied values; min/max: training envelope
     "geometry": {"scene", "walls": [{name, pts: [[x, z], ...]}], "outlet", "emitter", "blade", "bed"} or null,
     "particles": {"n", "shown", "unit": 1e-4, "x": [...], "z": [...], "r": [...],   # integers, x unit = m
                   "state": [0 reduced|1 resolved|2 outlet]} or null}

Frames repeat the last state when the loop does not tick (lockstep, paused); ``tick`` says so.
Read-only: no token is needed (the page shows what the service publishes on zenoh anyway).
"""
from __future__ import annotations

import asyncio
from pathlib import Path

import numpy as np
from fastapi import APIRouter, Request, WebSocket, WebSocketDisconnect
from fastapi.responses import HTMLResponse

from granrom.server.api import viewdata

router = APIRouter(tags=["view"])

PAGE = Path(__file__).resolve().parent.parent / "static" / "view.html"

PARTICLES_DEFAULT = 2000


def frame_of(svc, particles: int = PARTICLES_DEFAULT) -> dict:
    """The JSON frame for the current state of ``svc``'s loop (see module docstring)."""
    loop = getattr(svc, "loop", None)
    st = {"tick": 0, "sim_time": 0.0, "scene": svc.settings.scene, "mode": getattr(svc, "mode", None),
          "lockstep": bool(svc.settings.lockstep), "paused": False, "extrapolating": False, "envelope": None}
    if loop is None:
        return {**st, "grid": None}
    st.update(tick=int(loop.tick), sim_time=float(loop.sim_time), paused=bool(loop.paused),
              extrapolating=bool(loop.extrapolating))
    out = loop.last_outputs
    rt = loop.runtime
    if rt is None:
        return {**st, "grid": None}
    controls = viewdata.controls_table(rt, svc, viewdata.applied_controls(loop, rt))
    st.update(controls=controls, force_names=list(getattr(rt, "force_names", ()) or ()),
              geometry=viewdata.geometry(rt, svc), particles=viewdata.particle_sample(rt, particles))
    if out is None:  # no tick yet (lockstep before the first step)
        return {**st, "grid": None}
    g = rt.grid
    nx, ny, nz = g.shape
    vs = g.voxel_size
    o = np.asarray(out.grid_origin, dtype=np.float64)
    jy = ny // 2
    vel = np.asarray(out.velocity).reshape(nx, ny, nz, 3)[:, jy, :, :]
    occ = np.asarray(out.occupancy).reshape(nx, ny, nz)[:, jy, :]
    surf = np.asarray(out.surface, dtype=np.float64).reshape(nx, -1).mean(axis=1)
    force = None if out.blade_force is None else [float(x) for x in np.asarray(out.blade_force)[:3]]
    r = lambda a: np.round(a.astype(np.float64), 4).tolist()  # noqa: E731
    return {**st, "grid": {"nx": nx, "nz": nz, "x0": float(o[0]), "z0": float(o[2]), "dx": float(vs[0]),
                           "dz": float(vs[2]), "y": float(o[1] + (jy + 0.5) * vs[1])},
            "envelope": viewdata.envelope_report(rt, controls, out.occupancy),
            "surface": r(surf), "u": r(vel[:, :, 0]), "w": r(vel[:, :, 2]), "occ": occ.astype(int).tolist(),
            "force": force}


@router.get("/view", response_class=HTMLResponse, summary="live view of the loop (surface, velocity, force)")
def view() -> HTMLResponse:
    return HTMLResponse(PAGE.read_text(encoding="utf-8"))


@router.get("/view/frame", summary="one live-view frame as JSON (what the WebSocket sends)")
def view_frame(request: Request, particles: int = PARTICLES_DEFAULT) -> dict:
    return frame_of(request.app.state.service, min(viewdata.PARTICLES_MAX, max(0, int(particles))))


@router.websocket("/view/ws")
async def view_ws(ws: WebSocket, hz: float = 10.0, particles: int = PARTICLES_DEFAULT) -> None:
    await ws.accept()
    period = 1.0 / min(60.0, max(1.0, float(hz)))
    cap = min(viewdata.PARTICLES_MAX, max(0, int(particles)))
    svc = ws.app.state.service
    loop = asyncio.get_running_loop()
    nxt = loop.time()
    try:
        while True:
            await ws.send_json(frame_of(svc, cap))
            nxt += period
            delay = nxt - loop.time()
            if delay < 0:
                nxt = loop.time()
                delay = 0
            await asyncio.sleep(delay)
    except WebSocketDisconnect:
        return
    except Exception:  # the peer went away mid-send (ConnectionClosed/RuntimeError by server flavour)
        return
