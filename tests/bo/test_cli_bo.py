from typer.testing import CliRunner

from bofarm.cli import app


def test_bo_demo_runs_a_real_run() -> None:
    res = CliRunner().invoke(app, ["bo", "demo", "--n-init", "4", "--n-infill", "3", "--n-final", "2"])
    assert res.exit_code == 0, res.output
    lines = res.output.strip().splitlines()
    assert [ln.split()[1] for ln in lines[:-1]] == ["initial"] * 4 + ["infill"] * 3 + ["final"] * 2
    assert lines[-1].startswith("result: iteration")


def test_bo_demo_rejects_bad_config() -> None:
    res = CliRunner().invoke(app, ["bo", "demo", "--kernel", "rbf"])
    assert res.exit_code != 0
    assert "invalid BO config" in str(res.exception)
