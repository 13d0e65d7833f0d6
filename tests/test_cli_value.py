"""CLI smoke: distill -> fit-value -> evaluate adaptive/variable -> rho-sweep with figures; bad rho."""

import json

import pytest

from chunkrl.cli import main


@pytest.fixture(scope="module")
def policy_and_value(tmp_path_factory):
    root = tmp_path_factory.mktemp("v")
    assert main(["distill", "--task", "pendulum", "--H", "4", "--iterations", "1", "--steps-per-iteration", "200",
                 "--max-updates", "50", "--eval-episodes", "2", "--final-episodes", "2", "--out", str(root / "pi"),
                 "--quiet"]) == 0
    assert main(["fit-value", "--task", "pendulum", "--policy", str(root / "pi"), "--episodes", "2", "--epochs", "5",
                 "--out", str(root / "vc")]) == 0
    return root


def test_adaptive_and_variable_evaluate(policy_and_value, tmp_path):
    root = policy_and_value
    for kind in ("adaptive", "variable"):
        out = tmp_path / kind
        assert main(["evaluate", "--task", "pendulum", "--policy", str(root / "pi"), "--value", str(root / "vc"),
                     "--executor", kind, "--rho", "0.3", "--scale", "abs", "--episodes", "2", "--out", str(out)]) == 0
        ev = json.loads((out / "eval.json").read_text())
        assert 0.0 <= ev["chunk_usage"] <= 1.0 and 5.0 <= ev["control_hz"] <= 20.0 and ev["rho"] == 0.3


def test_rho_outside_unit_interval_is_refused(policy_and_value, tmp_path, capsys):
    root = policy_and_value
    assert main(["evaluate", "--task", "pendulum", "--policy", str(root / "pi"), "--value", str(root / "vc"),
                 "--executor", "adaptive", "--rho", "1.5", "--episodes", "1", "--out", str(tmp_path / "x")]) == 2
    assert "rho must be in (0, 1)" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_rho_sweep_writes_table_and_figures(policy_and_value, tmp_path):
    root = policy_and_value
    out = tmp_path / "rs"
    assert main(["rho-sweep", "--task", "pendulum", "--policy", str(root / "pi"), "--value", str(root / "vc"),
                 "--rhos", "0.1", "0.5", "--episodes", "2", "--scale", "abs", "--out", str(out)]) == 0
    data = json.loads((out / "rho_sweep.json").read_text())
    kinds = [r["executor"] for r in data["rows"]]
    assert kinds == ["fixed", "expert", "adaptive", "adaptive", "variable", "variable"]
    for name in ("rho_sweep.md", "fig6_9_rho_sweep.png", "fig6_8_regret_trace.png", "regret_trace.json"):
        assert (out / name).is_file()


def test_paired_regret_fit_sweep_and_tradeoff_plot(policy_and_value, tmp_path):
    root = policy_and_value
    assert main(["fit-value", "--task", "pendulum", "--policy", str(root / "pi"), "--episodes", "2", "--epochs", "5",
                 "--target", "paired-regret", "--out", str(tmp_path / "pv")]) == 0
    fit = json.loads((tmp_path / "pv" / "fit.json").read_text())
    assert fit["target"] == "paired_regret" and fit["samples"] == 400  # 2 Pendulum episodes x 200 states
    out = tmp_path / "prs"
    assert main(["rho-sweep", "--task", "pendulum", "--policy", str(root / "pi"), "--value", str(tmp_path / "pv"),
                 "--rhos", "0.1", "--episodes", "2", "--scale", "abs", "--executors", "adaptive", "--out", str(out)]) == 0
    assert "lowest control rate" in (out / "rho_sweep.md").read_text()
    png = tmp_path / "t.png"
    assert main(["plot", "--tradeoff", str(out), "--out", str(png)]) == 0 and png.stat().st_size > 1000
    assert main(["plot", "--tradeoff", str(tmp_path / "pv"), "--out", str(png)]) == 2  # no rho_sweep.json there
