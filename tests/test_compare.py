"""``fdo compare``: the paper's comparison, with the numbers the report claims checked here."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.helpers import example, run_fdo, variant_file


@pytest.fixture(scope="module")
def variants(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("compare")
    # The noisy case runs 10 s here (20 s by default) to keep the suite short.
    r = run_fdo(
        "compare",
        str(example("paper")),
        "--variants",
        "--noisy-duration",
        "10",
        "--out",
        str(out),
        timeout=600,
    )
    assert r.returncode == 0, r.stderr
    assert "report in" in r.stdout
    return out


def _metrics(out: Path, case: str, method: str) -> dict:  # type: ignore[type-arg]
    return json.loads((out / case / method / "metrics.json").read_text())


def test_report_has_the_papers_figures_and_tables(variants: Path) -> None:
    report = (variants / "report.md").read_text()
    for fig in (
        "fig1_states_delay_free.png",
        "fig2_errors_delayed.png",
        "fig3_errors_delayed_noisy.png",
        "fig4_kernel_states_noisy.png",
    ):
        assert (variants / fig).stat().st_size > 20_000
        assert f"]({fig})" in report
    for heading in ("## What was run", "## Accuracy", "## Bandwidth", "## Findings"):
        assert heading in report
    assert "centralised Kalman" in report


def test_bandwidth_kernel_11_luenberger_36(variants: Path) -> None:
    bw = json.loads((variants / "bandwidth.json").read_text())["methods"]
    assert set(bw) == {"kernel", "luenberger", "finite-time"}
    for m in bw.values():
        for e in m["edges"]:
            assert {
                "src",
                "dst",
                "floats_per_sending_sample",
                "messages",
                "payload_bytes",
                "wire_bytes",
            } <= set(e)
        assert {"floats_per_sending_sample", "messages", "payload_bytes", "wire_bytes"} <= set(
            m["totals"]
        )
    k, lu = bw["kernel"]["totals"], bw["luenberger"]["totals"]
    assert k["floats_per_sending_sample"] == pytest.approx(11)
    assert lu["floats_per_sending_sample"] == pytest.approx(36)
    assert k["floats_per_sending_sample"] / lu["floats_per_sending_sample"] == pytest.approx(
        0.31, abs=0.005
    )
    assert bw["finite-time"]["totals"]["floats_per_sending_sample"] == pytest.approx(36)
    # Fewer floats also means fewer payload bytes and messages (kernel sends from t_delta).
    assert k["payload_bytes"] < 0.45 * lu["payload_bytes"]
    assert "| kernel / luenberger | 0.306 |" in (variants / "report.md").read_text()


def test_under_delay_only_the_kernel_is_exact(variants: Path) -> None:
    k = _metrics(variants, "delayed", "kernel")
    assert k["fixed_time"] == pytest.approx(1.27)
    assert all(a["max_error_after_fixed_time"] <= 1e-6 for a in k["agents"])
    for method in ("luenberger", "finite-time"):
        m = _metrics(variants, "delayed", method)
        free = _metrics(variants, "delay-free", method)
        for a, af in zip(m["agents"], free["agents"], strict=True):
            # A delay-induced error: large after 1.27 s, far above the delay-free run's.
            assert a["max_error_after_fixed_time"] > 0.1
            assert a["rms_steady"] > 3 * af["rms_steady"]
            assert a["convergence_time"] is None


def test_with_delay_and_noise_the_kernel_is_most_accurate(variants: Path) -> None:
    rms = {
        m: [a["rms_steady"] for a in _metrics(variants, "noisy", m)["agents"]]
        for m in ("kernel", "luenberger", "finite-time")
    }
    kal = _metrics(variants, "noisy", "kernel")["kalman"]["rms_steady"]
    print(f"\nsteady-state RMS with delay and noise: {rms}; centralised Kalman {kal:.3e}")
    for i in range(4):
        assert rms["kernel"][i] < rms["luenberger"][i]
        assert rms["kernel"][i] < rms["finite-time"][i]


@pytest.mark.slow
def test_compare_as_a_swarm_measures_wire_bytes(tmp_path: Path) -> None:
    sc = variant_file(tmp_path, "paper", 2.0)
    r = run_fdo(
        "compare",
        str(sc),
        "--swarm",
        "--methods",
        "kernel,luenberger",
        "--out",
        str(tmp_path / "c"),
        timeout=600,
    )
    assert r.returncode == 0, r.stderr
    bw = json.loads((tmp_path / "c" / "bandwidth.json").read_text())["methods"]
    k, lu = bw["kernel"]["totals"], bw["luenberger"]["totals"]
    assert k["wire_bytes"] > k["payload_bytes"] > 0
    assert lu["wire_bytes"] > lu["payload_bytes"] > 0
    ratio = k["wire_bytes"] / lu["wire_bytes"]
    assert 0.1 < ratio < 0.6
    report = (tmp_path / "c" / "report.md").read_text()
    assert "measured below Zenoh" in report
    assert f"| {ratio:.3f} |" in report


def test_uniform_random_delay_and_the_20_s_noisy_window(variants: Path) -> None:
    """The other reading of the paper's delay (uniform in [0, 0.27] s); noisy runs last 20 s."""
    k = _metrics(variants, "uniform-delay", "kernel")
    assert all(a["max_error_after_fixed_time"] <= 1e-6 for a in k["agents"])
    # Fresh reconstruction: the first data arrive before the bound, so do the estimates.
    assert all(a["first_estimate_time"] < k["fixed_time"] for a in k["agents"])
    assert _metrics(variants, "noisy", "kernel")["duration"] == pytest.approx(10.0)
    report = (variants / "report.md").read_text()
    assert "over the last half of the run, [5, 10] s" in report
    assert "random delay uniform in [0, 0.27] s" in report
