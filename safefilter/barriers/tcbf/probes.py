"""Probes: hand-built patches whose answer is known, asked of a T-CBF model.

Each probe is a patch in the model's own height convention — heights relative
to the robot's z, the wheel-centre height, so level ground under the wheels
reads :data:`GROUND` (−0.065 m; the shipped models' ``ground_fill`` is
−0.06) — and a set of commands with the answer the simulator gives. The
patch geometry is :class:`~safefilter.terrain.PatchSpec`'s (rows along the
heading from the back edge, 0.8 m × 0.32 m, centre 0.14 m ahead of the
robot's centre; the front wheels sit :data:`FRONT_AXLE` = 0.156 m ahead).

=================  =====================================================  ==============================
probe              patch                                                  expected
=================  =====================================================  ==============================
``level``          level ground                                           safe at every command of the
                                                                          filter's box (v −0.8…1, ω ±1.5)
``side_slope_45``  a 45° cross slope (the robot stands rolled on it)       unsafe at every command
``rocks_10cm``     smooth rocks, 10 cm rms, ≈ 6 cm correlation length     unsafe driving at 0.5 and 1 m/s
``ledge_15cm``     a 15 cm step up 0.24 m ahead of the front wheels       unsafe driving into it at 0.5
                                                                          and 1 m/s, safe standing still
``rib_25cm``       a 25 cm high, 6 cm thick rib 0.2 m ahead of the        unsafe driving into it at 0.5
                   front wheels                                           and 1 m/s, safe standing still
``half_unknown``   level ground with the front half unknown (NaN)          never above ``level`` for the
                                                                          same command
=================  =====================================================  ==============================

(The ledge and the rib are the cases the simulator was branched on in the
T-CBF v2 issue: driving into them immobilizes the robot; standing still is
safe.)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from safefilter.errors import InputError
from safefilter.terrain.patches import PatchSpec

__all__ = ["GROUND", "FRONT_AXLE", "Probe", "ProbeResult", "standard_probes", "run_probes"]

GROUND = -0.065
"""Level ground under the wheels in the patch convention (heights relative to the wheel-centre z) [m]."""
FRONT_AXLE = 0.156
"""Front axle ahead of the robot's centre [m]."""

_BOX_V = (-0.8, -0.4, 0.0, 0.5, 1.0)
_BOX_W = (-1.5, 0.0, 1.5)


@dataclass(frozen=True)
class Probe:
    """A patch, commands and the expected answer per command.

    Attributes
    ----------
    name : str
    patch : ndarray, shape (rows, cols)
        Heights relative to the robot [m]; NaN = unknown.
    commands : ndarray, shape (K, 2)
        (v [m/s], ω [rad/s]).
    expect : tuple of str
        Per command: ``"safe"`` (h ≥ 0), ``"unsafe"`` (h < 0) or ``"not_above:<probe>"``
        (h at most the named probe's h for the same command).
    attitude : (float, float)
        The robot's (roll, pitch) [rad] on this patch (for models with ``attitude_inputs``).
    """

    name: str
    patch: np.ndarray
    commands: np.ndarray
    expect: tuple[str, ...]
    attitude: tuple[float, float] = (0.0, 0.0)


@dataclass(frozen=True)
class ProbeResult:
    """One (probe, command) answer."""

    probe: str
    v: float
    omega: float
    h: float
    expect: str
    ok: bool


def _along(spec: PatchSpec) -> np.ndarray:
    return spec.forward_offset + (np.arange(spec.rows) - (spec.rows - 1) / 2.0) * spec.resolution


def _across(spec: PatchSpec) -> np.ndarray:
    return (np.arange(spec.cols) - (spec.cols - 1) / 2.0) * spec.resolution


def _grid(commands_v, commands_w) -> np.ndarray:
    return np.array([(v, w) for v in commands_v for w in commands_w], dtype=np.float64)


def standard_probes(spec: PatchSpec | None = None, *, seed: int = 0) -> list[Probe]:
    """The probes of the module docstring for patches of ``spec`` (default :class:`PatchSpec`)."""
    spec = PatchSpec() if spec is None else spec
    s = _along(spec)[:, None] * np.ones((1, spec.cols))
    lat = np.ones((spec.rows, 1)) * _across(spec)[None, :]
    level = np.full((spec.rows, spec.cols), GROUND)
    box = _grid(_BOX_V, _BOX_W)
    driving = np.array([(0.5, 0.0), (1.0, 0.0)])
    into = np.array([(0.5, 0.0), (1.0, 0.0), (0.0, 0.0)])
    probes = [Probe("level", level, box, ("safe",) * len(box))]
    slope = GROUND + math.tan(math.radians(45.0)) * lat
    # rising to the robot's left: the body is rolled +45° about its x axis
    probes.append(Probe("side_slope_45", slope, box, ("unsafe",) * len(box), (math.radians(45.0), 0.0)))
    rng = np.random.default_rng(seed)
    from scipy.ndimage import gaussian_filter

    sigma = 0.06 / spec.resolution / 2.0
    noise = gaussian_filter(rng.normal(size=(spec.rows + 40, spec.cols + 40)), sigma)[20:-20, 20:-20]
    rocks = GROUND + 0.10 * (noise - noise.mean()) / noise.std()
    probes.append(Probe("rocks_10cm", rocks, driving, ("unsafe", "unsafe")))
    ledge_at = FRONT_AXLE + 0.24
    ledge = np.where(s >= ledge_at, GROUND + 0.15, GROUND)
    probes.append(Probe("ledge_15cm", ledge, into, ("unsafe", "unsafe", "safe")))
    rib_at = FRONT_AXLE + 0.20
    rib = np.where((s >= rib_at) & (s < rib_at + 0.06), GROUND + 0.25, GROUND)
    probes.append(Probe("rib_25cm", rib, into, ("unsafe", "unsafe", "safe")))
    half = level.copy()
    half[spec.rows // 2 :, :] = np.nan
    probes.append(Probe("half_unknown", half, box, ("not_above:level",) * len(box)))
    return probes


def run_probes(model: torch.nn.Module, probes: list[Probe] | None = None) -> list[ProbeResult]:
    """Ask ``model`` (a :class:`~safefilter.barriers.tcbf.TCBF`) every probe; one result per (probe, command)."""
    from safefilter.barriers.tcbf.network import TCBF

    if not isinstance(model, TCBF):
        raise InputError(f"model must be a TCBF, got {type(model).__name__}")
    cfg = model.config
    probes = standard_probes(PatchSpec(rows=cfg.rows, cols=cfg.cols)) if probes is None else probes
    dtype = next(model.parameters()).dtype
    answers: dict[str, np.ndarray] = {}
    with torch.no_grad():
        for p in probes:
            k = len(p.commands)
            patch = torch.tensor(np.repeat(p.patch[None], k, axis=0), dtype=dtype)
            u = torch.tensor(p.commands, dtype=dtype)
            att = torch.tensor(np.repeat(np.array([p.attitude]), k, axis=0), dtype=dtype)
            answers[p.name] = model(patch, u, att).double().numpy()
    out = []
    for p in probes:
        for (v, w), h, exp in zip(p.commands, answers[p.name], p.expect):
            if exp == "safe":
                ok = bool(h >= 0)
            elif exp == "unsafe":
                ok = bool(h < 0)
            else:
                ref = exp.split(":", 1)[1]
                ref_probe = next(q for q in probes if q.name == ref)
                j = int(np.flatnonzero(np.all(ref_probe.commands == (v, w), axis=1))[0])
                ok = bool(h <= answers[ref][j])
            out.append(ProbeResult(p.name, float(v), float(w), float(h), exp, ok))
    return out
