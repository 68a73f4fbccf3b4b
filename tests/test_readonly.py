"""A read-only install: ``validate`` and ``run`` as a user who can write neither the
package's ``__pycache__`` nor ``$HOME`` (a system-wide install, a container image).

numba's ``cache=True`` raised "no locator available" there; importing the package now
chooses the cache's folder (``iiwa_coop._choose_numba_cache``). The package is a read-only
copy of this tree; as root, the command runs without capabilities (``setpriv``), so that
file modes bind it as they bind any other user.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from iiwa_coop.run.runner import COMPILE_NOTE

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "scenarios" / "circle10.yaml"
SHORT = ["--set", "mode=kinematic", "--set", "duration=0.05", "--set", "output.video=false"]
NO_PLOTS = ["--set", "output.plots=false"]
pytestmark = pytest.mark.e2e


def _as_unprivileged() -> list[str]:
    if os.geteuid() != 0:
        return []
    setpriv = shutil.which("setpriv")
    if setpriv is None:
        pytest.skip("running as root and setpriv (util-linux) is not installed")
    return [setpriv, "--bounding-set=-all", "--inh-caps=-all"]


def _set_modes(top: Path, file_mode: int, dir_mode: int) -> None:
    for folder, _, files in os.walk(top):
        os.chmod(folder, dir_mode)
        for name in files:
            os.chmod(Path(folder) / name, file_mode)


@pytest.fixture
def readonly(tmp_path: Path):
    """A read-only copy of the package (and the assets beside it) and an unwritable HOME."""
    tree = tmp_path / "tree"
    skip = shutil.ignore_patterns("__pycache__")
    shutil.copytree(ROOT / "iiwa_coop", tree / "iiwa_coop", ignore=skip)
    shutil.copytree(ROOT / "assets", tree / "assets", ignore=skip)
    home = tmp_path / "home"
    home.mkdir()
    for folder in (tree, home):
        _set_modes(folder, 0o444, 0o555)
    yield tree, home
    for folder in (tree, home):
        _set_modes(folder, 0o644, 0o755)


def _python(
    tree: Path, home: Path, tmp: Path, *args: str, **more_env: str
) -> subprocess.CompletedProcess:
    """``python ARGS`` with the copy first on the path, HOME and TMPDIR as given, nothing
    else of this environment (no NUMBA_CACHE_DIR, no XDG_CACHE_HOME)."""
    env = more_env | {
        "PATH": os.environ["PATH"],
        "PYTHONPATH": str(tree),
        "HOME": str(home),
        "TMPDIR": str(tmp),
        "MUJOCO_GL": "disable",
    }
    command = [*_as_unprivileged(), sys.executable, *args]
    return subprocess.run(command, env=env, cwd=tmp, capture_output=True, text=True, timeout=900)


def _iiwa_coop(tree: Path, home: Path, tmp: Path, *args: str) -> subprocess.CompletedProcess:
    return _python(tree, home, tmp, "-m", "iiwa_coop.cli", *args)


def test_a_readonly_install_caches_in_a_private_temporary_folder(readonly, tmp_path):
    """From an empty cache: ``validate``, then a first run that says it compiles, then a
    second that does not and says where its time went."""
    tree, home = readonly
    out = tmp_path / "runs"
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    where = _python(tree, home, tmp, "-c", "import iiwa_coop; print(iiwa_coop.__file__)")
    assert where.stdout.strip() == str(tree / "iiwa_coop" / "__init__.py"), where.stderr
    done = _iiwa_coop(tree, home, tmp, "validate", str(SCENARIO), *SHORT)
    assert done.returncode == 0, done.stderr
    assert "numba" not in done.stderr and "Matplotlib" not in done.stderr, done.stderr
    for kind in ("numba", "matplotlib"):  # a private folder each, shared by the processes
        (cache,) = tmp.glob(f"iiwa-coop-{kind}-*")
        assert cache.stat().st_mode & 0o777 == 0o700
    (cache,) = tmp.glob("iiwa-coop-numba-*")
    assert list(cache.rglob("*.nbi")), "the kernels' cache index is in the private folder"
    assert not list(tree.rglob("*.nbi")) and not list(home.iterdir())
    # the first run compiles the controller into that folder and says so; the second does not
    first = _iiwa_coop(tree, home, tmp, "run", str(SCENARIO), *SHORT, "--set", f"output.dir={out}")
    assert first.returncode == 0, first.stderr
    assert f"progress: {COMPILE_NOTE}" in first.stderr.splitlines()
    (summary,) = out.glob("circle10-*/summary.json")
    assert json.loads(summary.read_text())["status"] == "completed"
    second = _iiwa_coop(tree, home, tmp, "run", str(SCENARIO), *SHORT, *NO_PLOTS,
                        "--set", f"output.dir={tmp_path / 'again'}")  # fmt: skip
    assert second.returncode == 0, second.stderr
    assert COMPILE_NOTE not in second.stderr
    # where the time went, one figure per part, and what the folder got
    (line,) = [x for x in second.stdout.splitlines() if x.startswith("run folder: ")]
    spent = re.search(
        r"\((\S+) s: (\S+) s loading and checks, (\S+) s start-up, (\S+) s simulating, "
        r"(\S+) s metrics and writing\)$",
        line,
    )
    assert spent is not None, line
    total, *parts = map(float, spent.groups())
    assert sum(parts) == pytest.approx(total, abs=0.25)  # each part rounded to 0.1 s
    assert "; writing the run folder (summary and time series)" in second.stderr
    assert "realtime factor (start-up left out)" in second.stdout


def test_no_writable_folder_turns_the_cache_off_and_says_so_once(readonly, tmp_path):
    tree, home = readonly
    # /tmp is writable by everyone: name an unwritable temporary folder instead. Matplotlib
    # needs a writable folder of its own (it raises without one): MPLCONFIGDIR gives it one.
    cli = f"import tempfile, runpy; tempfile.tempdir = {str(home)!r}; " + (
        "runpy.run_module('iiwa_coop.cli', run_name='__main__')"
    )
    mpl = tmp_path / "matplotlib"
    mpl.mkdir()
    validate = ("-c", cli, "validate", str(SCENARIO), *SHORT)
    done = _python(tree, home, tmp_path, *validate, MPLCONFIGDIR=str(mpl))
    assert done.returncode == 0, done.stderr
    lines = [line for line in done.stderr.splitlines() if "numba" in line]
    assert len(lines) == 1 and "compile cache is off" in lines[0], done.stderr
    assert not list(tree.rglob("*.nbi")) and not list(home.iterdir())
