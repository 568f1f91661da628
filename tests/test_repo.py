"""Repository hygiene: the README's commands, CI and lint agree; a clone stands alone.

CI must run exactly the README's test command; a drift between the two is a
silent way to stop testing what users run. A clone into an empty folder must
have everything it needs: no tracked file may point outside the repository,
the tests find their data without environment variables, and the core install
works without the optional ``mjx`` extra.
"""

import pathlib
import re
import shutil
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _readme_commands() -> list[str]:
    text = (ROOT / "README.md").read_text()
    blocks = re.findall(r"```(?:bash|sh)\n(.*?)```", text, flags=re.S)
    return [line.strip() for b in blocks for line in b.splitlines() if line.strip()]


def test_readme_opens_with_two_setup_commands():
    commands = _readme_commands()
    assert len(commands) >= 2
    run_main, run_tests = commands[0], commands[1]
    assert "pip install" in run_main and "experiments/" in run_main
    assert "pip install" in run_tests and "pytest" in run_tests


def test_ci_runs_the_readme_test_command():
    run_tests = _readme_commands()[1]
    ci_lines = [ln.strip() for ln in (ROOT / ".ci" / "run").read_text().splitlines()]
    assert run_tests in ci_lines


def test_ruff_clean():
    ruff = shutil.which("ruff") or str(pathlib.Path(sys.executable).parent / "ruff")
    if not pathlib.Path(ruff).exists():
        pytest.fail("ruff is not installed: it is part of the 'test' extra")
    result = subprocess.run(
        [ruff, "check", str(ROOT)], capture_output=True, text=True, cwd=ROOT
    )
    assert result.returncode == 0, result.stdout + result.stderr


def test_ruff_format_clean():
    ruff = shutil.which("ruff") or str(pathlib.Path(sys.executable).parent / "ruff")
    result = subprocess.run(
        [ruff, "format", "--check", str(ROOT)], capture_output=True, text=True, cwd=ROOT
    )
    assert result.returncode == 0, result.stdout + result.stderr


# -- A clone stands on its own ------------------------------------------------

# Written split so that this file does not match itself.
_OUTSIDE_PATTERNS = (
    "../" + "shared",
    "shared" + "/specs",
    "shared" + "/reference",
    "ACERJAX" + "_SHARED",
)
# Absolute paths of a development machine. Run records (docs/results/**.json)
# may keep the command line a run was given on its machine (``--out`` …); they
# are data, not references the software or the docs follow.
_HOME_PATTERNS = ("/" + "work/", "/" + "root/", "/" + "home/")


def _patterns_for(rel: pathlib.Path) -> tuple[str, ...]:
    if rel.parts[:2] == ("docs", "results") and rel.suffix == ".json":
        return _OUTSIDE_PATTERNS
    return _OUTSIDE_PATTERNS + _HOME_PATTERNS


def _tracked_files() -> list[pathlib.Path]:
    out = subprocess.run(
        ["git", "ls-files", "-z"], capture_output=True, text=True, cwd=ROOT
    )
    if out.returncode != 0:  # not a git checkout (e.g. an sdist): walk the tree
        skip = {".git", ".venv", "__pycache__", ".pytest_cache", ".ruff_cache"}
        return [
            p
            for p in ROOT.rglob("*")
            if p.is_file() and not skip.intersection(p.relative_to(ROOT).parts)
        ]
    return [ROOT / name for name in out.stdout.split("\0") if name]


def test_no_tracked_file_refers_outside_the_repository():
    offenders = []
    for path in _tracked_files():
        if not path.is_file():  # deleted in the work tree, not yet committed
            continue
        data = path.read_bytes()
        if b"\0" in data[:8192]:  # binary (npz, png)
            continue
        text = data.decode("utf-8", errors="replace")
        rel = path.relative_to(ROOT)
        patterns = _patterns_for(rel)
        for n, line in enumerate(text.splitlines(), 1):
            for pattern in patterns:
                if pattern in line:
                    offenders.append(f"{rel}:{n}: {pattern!r}: {line.strip()[:100]}")
    assert not offenders, "paths outside the repository:\n" + "\n".join(offenders)


def test_tests_find_their_data_without_environment_variables():
    data = ROOT / "tests" / "data" / "octopus"
    assert len(list(data.glob("*.npz"))) == 7
    conftest = (ROOT / "tests" / "envs" / "conftest.py").read_text()
    assert "os.environ" not in conftest and "getenv" not in conftest
    # Environment variables the tests may read: none of them locates data.
    allowed = {"ACERJAX_JAX_CACHE", "ACERJAX_NOTEBOOK_TEST", "XLA_FLAGS"}
    for path in (ROOT / "tests").rglob("*.py"):
        text = path.read_text()
        names = set(re.findall(r"environ(?:\.get)?\(\s*[\"'](\w+)[\"']", text))
        names |= set(re.findall(r"environ\[\s*[\"'](\w+)[\"']\s*\]", text))
        names |= set(re.findall(r"getenv\(\s*[\"'](\w+)[\"']", text))
        assert names <= allowed, f"{path.relative_to(ROOT)} reads {names - allowed}"


def test_core_import_needs_no_mjx_extra():
    # Pretend the extra's packages are not installed: acerjax and the fixed
    # point still import, and the half-cheetah and the peers name the extra.
    code = """
import sys
class NotInstalled:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in ("mujoco", "brax"):
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
sys.meta_path.insert(0, NotInstalled())
import acerjax
from acerjax import fixed_point
fixed_point()
for module in (
    "acerjax.envs.cheetah",
    "acerjax.envs.cheetah_c",
    "acerjax.envs.cheetah_model",
    "acerjax.peers",
):
    try:
        __import__(module)
    except ImportError as err:
        assert "pip install 'acerjax[mjx]'" in str(err), err
    else:
        raise AssertionError(module + " imported without the extra")
assert not any(m.split(".")[0] in ("brax", "mujoco") for m in sys.modules)
print("ok")
"""
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT
    )
    assert result.returncode == 0, result.stderr[-3000:]
    assert result.stdout.strip().endswith("ok")
