"""Probes: patches whose answer the simulator knows, asked of the shipped T-CBF (and checks of the probe code)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from safefilter.barriers.tcbf import TCBF, TCBFConfig, load_default
from safefilter.barriers.tcbf.probes import GROUND, run_probes, standard_probes
from safefilter.errors import InputError


def test_probe_patches_have_the_geometry_they_claim():
    probes = {p.name: p for p in standard_probes()}
    level = probes["level"].patch
    assert level.shape == (100, 40) and np.all(level == GROUND)
    slope = probes["side_slope_45"].patch
    rise = (slope[:, -1] - slope[:, 0]) / (39 * 0.008)  # across the patch, left minus right
    np.testing.assert_allclose(rise, 1.0, rtol=1e-12)  # tan 45°
    rocks = probes["rocks_10cm"].patch
    assert rocks.std() == pytest.approx(0.10, rel=1e-9) and rocks.mean() == pytest.approx(GROUND, abs=1e-12)
    ledge = probes["ledge_15cm"].patch
    assert ledge.max() - ledge.min() == pytest.approx(0.15) and ledge[0, 0] == GROUND and ledge[-1, 0] > GROUND
    half = probes["half_unknown"].patch
    assert np.isnan(half[50:]).all() and not np.isnan(half[:50]).any()


class _Const(TCBF):
    """h = v: safe standing still or driving forward, unsafe reversing."""

    def forward(self, patch, u, attitude=None):
        return u[:, 0].to(torch.float32).clone()


def test_run_probes_judges_each_command_by_its_expectation():
    results = run_probes(_Const(TCBFConfig()))
    by = {(r.probe, r.v, r.omega): r for r in results}
    assert by[("level", 1.0, 0.0)].ok and not by[("level", -0.8, 0.0)].ok  # h = v < 0 reversing
    assert not by[("ledge_15cm", 0.5, 0.0)].ok and by[("ledge_15cm", 0.0, 0.0)].ok
    assert all(r.ok for r in results if r.probe == "half_unknown")  # equal to level: "not above" holds
    with pytest.raises(InputError):
        run_probes(torch.nn.Linear(2, 1))


# --------------------------------------------------------------- the shipped model
SHIPPED_FAILS: dict[str, str] = {}
"""(probe, command) cases the shipped model is known to get wrong, with why (a strict xfail each); see
MODEL_CARD.md. Empty since 2026-12-22 (weight decay 1e-5): its predecessor, now ``tcbf_v2_all``, called
driving into the 15 cm ledge at 0.5 m/s barely safe (h = +0.024)."""


def _key(probe: str, v: float, omega: float) -> str:
    return f"{probe} v={v:g} w={omega:g}"


def _cases():
    out = []
    for r in run_probes(load_default()):
        key = _key(r.probe, r.v, r.omega)
        marks = [pytest.mark.xfail(strict=True, reason=SHIPPED_FAILS[key])] if key in SHIPPED_FAILS else []
        out.append(pytest.param((r.probe, r.v, r.omega), id=key.replace(" ", "-"), marks=marks))
    return out


@pytest.fixture(scope="module")
def shipped():
    return {(r.probe, r.v, r.omega): r for r in run_probes(load_default())}


@pytest.mark.parametrize("case", _cases())
def test_the_shipped_model_answers_the_probe(shipped, case):
    r = shipped[case]
    assert r.ok, f"{_key(*case)}: h = {r.h:+.3f}, expected {r.expect}"
