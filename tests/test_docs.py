"""The documentation builds without a warning and every example in it runs.

Runs ``sphinx-build -W -b html`` and ``sphinx-build -W -b doctest`` on docs/
(about 30 s together).  The Cython part of the extension tutorial compiles two
extensions; it runs only in the slow test (``-m slow``), which sets
``GRANULAR_DOCS_CYTHON=1``.
"""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"

pytestmark = pytest.mark.skipif(importlib.util.find_spec("sphinx") is None,
                                reason="sphinx is not installed (pip install granular-edmd[docs])")


def _sphinx(builder: str, out: Path, **env_extra) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT)] + [p for p in [env.get("PYTHONPATH")] if p])
    env.update(env_extra)
    cmd = [sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-b", builder,
           "-d", str(out / "doctrees"), str(DOCS), str(out / builder)]
    return subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)


def _check(proc: subprocess.CompletedProcess, out: Path, builder: str) -> None:
    report = ""
    if builder == "doctest" and (out / builder / "output.txt").exists():
        report = (out / builder / "output.txt").read_text(encoding="utf-8")
    assert proc.returncode == 0, (
        f"sphinx-build -b {builder} failed ({proc.returncode})\n--- stderr ---\n{proc.stderr}"
        f"\n--- stdout ---\n{proc.stdout[-4000:]}\n--- output.txt ---\n{report[-6000:]}")


def test_html_builds_without_warnings(tmp_path):
    proc = _sphinx("html", tmp_path)
    _check(proc, tmp_path, "html")
    html = tmp_path / "html"
    for page in ("index", "quickstart", "theory", "tutorial_extending", "api", "report",
                 "contract", "guide/scenes", "guide/boundaries", "guide/collision_laws",
                 "guide/running", "guide/observables", "guide/sweeps", "guide/rendering"):
        assert (html / f"{page}.html").is_file(), page
    api = (html / "api.html").read_text(encoding="utf-8")
    for module in ("granular.scene", "granular.simulation", "granular.boundaries", "granular.rules"):
        assert f'id="module-{module}"' in api, module


def test_doctests_pass(tmp_path):
    proc = _sphinx("doctest", tmp_path)
    _check(proc, tmp_path, "doctest")
    report = (tmp_path / "doctest" / "output.txt").read_text(encoding="utf-8")
    assert "0 failures in tests" in report


@pytest.mark.slow
@pytest.mark.build
def test_cython_tutorial_compiles_and_matches(tmp_path):
    proc = _sphinx("doctest", tmp_path, GRANULAR_DOCS_CYTHON="1")
    _check(proc, tmp_path, "doctest")
    report = (tmp_path / "doctest" / "output.txt").read_text(encoding="utf-8")
    assert "0 failures in tests" in report
