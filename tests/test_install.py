"""Install without root: the headless-GL probe of scripts/setup_gl.sh (GL present / absent, system
packages skipped), and training / fitting on existing data with every GL module blocked."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

from tiny_cli import TINY_FIT, TINY_TRAIN

REPO = Path(__file__).resolve().parents[1]
SETUP_GL = REPO / "scripts" / "setup_gl.sh"
GL_MODULES = ("pyrender", "OpenGL", "pyglet", "glfw", "EGL")


def _fake_tools(tmp_path: Path) -> tuple[Path, Path]:
    """A bin folder whose apt-get / sudo / dpkg only record their calls; and the log."""
    bin_dir, log = tmp_path / "bin", tmp_path / "calls.log"
    bin_dir.mkdir()
    for name in ("apt-get", "sudo", "dpkg", "dpkg-query"):
        tool = bin_dir / name
        # sudo -n true fails: a password would be needed
        body = 'if [ "$1" = "-n" ] && [ "$2" = "true" ]; then exit 1; fi\n' if name == "sudo" else ""
        tool.write_text(f'#!/bin/sh\necho "{name} $*" >> "{log}"\n{body}exit 0\n')
        tool.chmod(0o755)
    return bin_dir, log


def _gl_blocker(tmp_path: Path) -> Path:
    """A folder that, first on PYTHONPATH, makes ``import pyrender`` fail as on a machine without libEGL."""
    block = tmp_path / "no_gl"
    (block / "pyrender").mkdir(parents=True)
    (block / "pyrender" / "__init__.py").write_text(
        'raise ImportError("simulated: libEGL.so.1: cannot open shared object file")\n')
    return block


def _run_setup_gl(env_extra: dict[str, str], path_prefix: Path | None = None) -> subprocess.CompletedProcess:
    # the caller's own choices (make test run with ANERF_SKIP_SYSTEM_PACKAGES=1) must not leak in
    env = {k: v for k, v in os.environ.items()
           if k not in ("PYOPENGL_PLATFORM", "ANERF_SKIP_SYSTEM_PACKAGES", "ANERF_REQUIRE_GL")}
    env.update(env_extra)
    if path_prefix is not None:
        env["PATH"] = f"{path_prefix}:{env['PATH']}"
    return subprocess.run(["bash", str(SETUP_GL), sys.executable], cwd=REPO, env=env, capture_output=True,
                          text=True, timeout=300)


def test_setup_gl_finds_working_gl_without_asking_dpkg(tmp_path):
    bin_dir, log = _fake_tools(tmp_path)
    run = _run_setup_gl({}, bin_dir)
    assert run.returncode == 0, run.stderr
    assert "headless GL works: PYOPENGL_PLATFORM=" in run.stdout
    assert not log.exists()  # no dpkg, no apt-get, no sudo when GL already renders


def test_setup_gl_without_gl_and_system_packages_skipped(tmp_path):
    bin_dir, log = _fake_tools(tmp_path)
    env = {"PYTHONPATH": str(_gl_blocker(tmp_path)), "ANERF_SKIP_SYSTEM_PACKAGES": "1"}
    run = _run_setup_gl(env, bin_dir)
    assert run.returncode == 0, run.stderr  # the rest of anerf works without GL
    assert "egl does not render" in run.stderr and "osmesa does not render" in run.stderr
    assert "conda install -c conda-forge mesalib" in run.stdout and "do not need it" in run.stdout
    assert not log.exists()
    strict = _run_setup_gl({**env, "ANERF_REQUIRE_GL": "1"}, bin_dir)
    assert strict.returncode == 1


def test_setup_gl_without_gl_tries_apt_only_when_it_may(tmp_path):
    bin_dir, log = _fake_tools(tmp_path)
    run = _run_setup_gl({"PYTHONPATH": str(_gl_blocker(tmp_path))}, bin_dir)
    assert run.returncode == 0, run.stderr
    calls = log.read_text() if log.exists() else ""
    if os.getuid() == 0:  # root: apt-get directly (the fake installs nothing, so the routes follow)
        assert "apt-get install -y -qq libegl1 libegl-mesa0 libgl1-mesa-dri libosmesa6" in calls
        assert "sudo" not in calls.replace("sudo -n true", "")
    else:  # sudo wants a password: nothing is installed, nothing waits for input
        assert "apt-get" not in calls and "not root and sudo needs a password" in run.stdout
    assert "dpkg" not in calls
    assert "conda-forge mesalib" in run.stdout


def test_setup_scripts_never_ask_dpkg():
    for script in ("setup.sh", "setup_gl.sh"):
        code = [line for line in (REPO / "scripts" / script).read_text().splitlines()
                if not line.lstrip().startswith("#")]
        assert not [line for line in code if "dpkg" in line], script


_NO_GL_RUN = textwrap.dedent("""
    import importlib.abc, sys
    BLOCKED = {blocked!r}

    class NoGL(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] in BLOCKED:
                raise ImportError(f"GL module {{name}} imported by training / fitting")
            return None

    sys.meta_path.insert(0, NoGL())
    from anerf.cli import main
    import anerf.commands.fit, anerf.commands.train, anerf.train.fit, anerf.train.adversarial  # noqa: F401
    args = sys.argv[1:]
    split = args.index("--")
    assert main(args[:split]) == 0
    assert main(args[split + 1:]) == 0
    loaded = sorted(m for m in sys.modules if m.split(".")[0] in BLOCKED)
    assert not loaded, loaded
    print("NO-GL-OK")
""")


def test_fit_and_train_on_existing_data_import_no_gl(tiny_chairs, tmp_path):
    """With pyrender / OpenGL / pyglet unimportable, `anerf fit` and `anerf train` run to the end."""
    fit = ["fit", str(tiny_chairs / "chair_00000"), "--out", str(tmp_path / "fit"), "--iters", "2", *TINY_FIT]
    train = ["train", str(tiny_chairs), "--out", str(tmp_path / "train"), "--iters", "2", *TINY_TRAIN]
    env = {k: v for k, v in os.environ.items() if k != "PYOPENGL_PLATFORM"}
    env["PYTHONPATH"] = str(REPO)
    run = subprocess.run([sys.executable, "-c", _NO_GL_RUN.format(blocked=GL_MODULES), *fit, "--", *train],
                         cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert run.returncode == 0 and "NO-GL-OK" in run.stdout, run.stderr[-3000:]
    assert (tmp_path / "fit" / "checkpoints" / "latest.pt").is_file()
    assert (tmp_path / "train" / "checkpoints" / "latest.pt").is_file()
