"""`cagetrack ident` as a process: writes coefficients and a plot, refuses bad input clearly."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from cagetrack.scenario import SCENARIO_DIR
from cagetrack.vehicle import load_coefficients

ARIES = load_coefficients("aries")


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "cagetrack.app", *args], capture_output=True, text=True,
                          timeout=240, env={"COLUMNS": "200", "PATH": "/usr/bin:/bin"})


@pytest.fixture(scope="module")
def excitation_csv(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("cli") / "excitation.csv"
    done = _cli("sim", "ident-excitation", "--out", str(path))
    assert done.returncode == 0, done.stderr
    return path


def test_ident_writes_loadable_coefficients_and_a_figure_9_plot(excitation_csv: Path, tmp_path: Path) -> None:
    """`ident trace.csv --window 10: --out x.toml --plot x.png` exits 0, the file loads, Mq within 2 %."""
    out, png = tmp_path / "id.toml", tmp_path / "id.png"
    done = _cli("ident", str(excitation_csv), "--window", "10:", "--out", str(out), "--plot", str(png))
    assert done.returncode == 0, done.stderr
    assert "cond(H)" in done.stdout and "relative error" in done.stdout
    ident = load_coefficients(out)
    assert ident.Mq == pytest.approx(ARIES.Mq, rel=0.02)
    assert ident.Zdpl == ARIES.Zdpl and ident.Mtheta == ARIES.Mtheta
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000


def test_identified_file_drives_a_simulation(excitation_csv: Path, tmp_path: Path) -> None:
    """A scenario with design = the identified file runs under `cagetrack sim`; the file is what the controllers are
    designed from (the same scenario naming a design file that is not there is refused, naming it)."""
    out = tmp_path / "id.toml"
    assert _cli("ident", str(excitation_csv), "--window", "10:", "--out", str(out)).returncode == 0
    sc = tmp_path / "fig10-identified.toml"
    text = (SCENARIO_DIR / "fig10.toml").read_text()
    sc.write_text(text.replace("[vehicle]\n", f'[vehicle]\ndesign = "{out}"\n', 1))
    done = _cli("sim", str(sc))
    assert done.returncode == 0, done.stderr
    assert "RMS error" in done.stdout
    gone = tmp_path / "gone.toml"
    sc.write_text(text.replace("[vehicle]\n", f'[vehicle]\ndesign = "{gone}"\n', 1))
    done = _cli("sim", str(sc))
    assert done.returncode == 2 and "gone.toml" in done.stderr, done.stderr


def test_missing_log_exits_2_with_a_message(tmp_path: Path) -> None:
    """A missing log file gives exit code 2 and says which file is missing."""
    done = _cli("ident", str(tmp_path / "nope.csv"))
    assert done.returncode == 2
    assert "not found" in done.stderr and "nope.csv" in done.stderr


def test_window_outside_the_log_exits_2(excitation_csv: Path) -> None:
    """A window past the end of the run is refused with the log's time span in the message."""
    done = _cli("ident", str(excitation_csv), "--window", "5000:6000")
    assert done.returncode == 2
    assert "outside the log" in done.stderr


def test_constant_depth_run_is_refused_by_the_cli(tmp_path: Path) -> None:
    """A run that only holds depth is refused with the ill-conditioning message and nothing is written."""
    sc = tmp_path / "hold.toml"
    sc.write_text('[scenario]\nname = "hold"\nduration_s = 120.0\n[vehicle]\ninitial_depth_m = 4.0\n'
                  '[control]\nmode = "depth_hold"\ndepth_schedule = [[0, 4.0]]\n')
    csv = tmp_path / "hold.csv"
    assert _cli("sim", str(sc), "--out", str(csv)).returncode == 0
    out = tmp_path / "never.toml"
    done = _cli("ident", str(csv), "--out", str(out))
    assert done.returncode == 2
    assert "ill-conditioned" in done.stderr
    assert not out.exists()


def test_bad_options_are_refused(excitation_csv: Path) -> None:
    """An unknown method, a garbage window, or a missing base-coefficients file each exit 2 with a reason."""
    for args, why in ((["--method", "magic"], "method"), (["--window", "abc"], "START:END"),
                      (["--coeffs", "/nonexistent/x.toml"], "not found")):
        done = _cli("ident", str(excitation_csv), *args)
        assert done.returncode == 2, args
        assert why in done.stderr, (args, done.stderr)
