"""The headless CLI: deform-sim run / export-brep."""
import subprocess
import sys

import numpy as np

from deform_sim_ros.cli import main


def test_run_writes_the_trajectory_npz(tmp_path, capsys):
    out = tmp_path / "flag.npz"
    assert main(["run", "flag", "--seconds", "0.2", "--out", str(out), "--profile"]) == 0
    d = np.load(out)
    n = len(d["t"])
    assert d["positions"].shape == (n, 80, 3) and d["energy"].shape == (n,) and d["faces"].shape == (126, 3)
    assert d["t"][-1] == 0.2 or abs(d["t"][-1] - 0.2) < 1e-9
    last = capsys.readouterr().out.strip().splitlines()[-1]
    assert last.startswith("step_us_median=") and float(last.split("=")[1]) > 0


def test_run_overrides_dt_and_integrator_and_writes_pngs(tmp_path, capsys):
    assert main(["run", "sphere_fig3", "--seconds", "0.01", "--dt", "5e-4", "--integrator", "rk4", "--png", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "integrator=rk4" in out and "dt=0.0005s" in out
    assert (tmp_path / "sphere_fig3.png").stat().st_size > 10_000


def test_a_bad_scene_exits_2_with_the_field_named(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("body: {shape: icosphere, level: 9}\nmodel: {type: navier_fd, young: 1, poisson: 0.3}\n")
    assert main(["run", str(bad)]) == 2
    assert "body.level" in capsys.readouterr().err


def test_export_brep_console_script(tmp_path):
    r = subprocess.run([sys.executable, "-m", "deform_sim_ros.cli", "export-brep", "--level", "2", str(tmp_path)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert sum(1 for _ in open(tmp_path / "faces.txt")) == 320
