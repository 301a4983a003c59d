"""The shipped model's card (`safefilter/models/tcbf_default.card.md`) is what `safefilter model-card` prints."""

from __future__ import annotations

import re

from safefilter.barriers.tcbf import default_model_path
from safefilter.cli import main

_PROBE_ROW = re.compile(r"^\| (\w+) \| (.+?) \| (\S+) \| (.+?) \| (.+?) \|$")


def _split(text: str) -> tuple[list[str], list[tuple[str, ...]]]:
    """Lines outside the probe table exactly; probe rows as (probe, commands, expected, h, right)."""
    lines, probes, in_probes = [], [], False
    for line in text.splitlines():
        if line.startswith("### Probes"):
            in_probes = True
        m = _PROBE_ROW.match(line) if in_probes else None
        if m and not line.startswith("| probe") and not line.startswith("|---"):
            probes.append(m.groups())
        else:
            lines.append(line)
    return lines, probes


def _values(h: str) -> list[float]:
    return [float(v) for v in re.findall(r"[+-]\d+\.\d+", h)]


def test_the_committed_card_is_regenerated_by_the_command(capsys):
    assert main(["model-card"]) == 0
    printed = capsys.readouterr().out
    committed = default_model_path().with_name("tcbf_default.card.md").read_text()
    got_lines, got_probes = _split(printed)
    want_lines, want_probes = _split(committed)
    assert got_lines == want_lines  # every metric, count and command: exactly
    assert [p[:3] + p[4:] for p in got_probes] == [p[:3] + p[4:] for p in want_probes]
    for got, want in zip(got_probes, want_probes):  # probe h: float32 network, rounding may differ by a digit
        for a, b in zip(_values(got[3]), _values(want[3])):
            assert abs(a - b) <= 2e-3, (got, want)
