"""The console commands' Hydra app: packaged configs (a built wheel runs from any directory), one-line errors."""

from __future__ import annotations

import os
import shutil
import site
import subprocess
import sys
import sysconfig
import venv
import zipfile
from pathlib import Path

import pytest

from bagdata.cli.app import FULL_ERROR_ENV, NO_DRIVER_NOTICE, error_line, hydra_app, torch_threads

REPO = Path(__file__).resolve().parents[1]


def _run_app(monkeypatch, capsys, task, *overrides: str) -> tuple[int, list[str]]:
    """Run ``hydra_app("bodies")(task)`` in process with ``overrides``; its exit status and stderr lines."""
    monkeypatch.setattr(sys, "argv", ["bag-test", *overrides])
    code = 0
    try:
        hydra_app("bodies")(task)()
    except SystemExit as stop:
        code = stop.code
    return code, [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]


def _fails(cfg):
    raise ValueError(f"num_bodies must be even, got {cfg.num_bodies}")


def test_task_error_is_one_last_line(tmp_path, monkeypatch, capsys):
    monkeypatch.delenv(FULL_ERROR_ENV, raising=False)
    code, err = _run_app(monkeypatch, capsys, _fails, f"out_dir={tmp_path}", "num_bodies=3")
    assert code == 1
    assert err[-1] == "error: num_bodies must be even, got 3"
    assert not any("Traceback" in ln for ln in err)
    assert FULL_ERROR_ENV not in os.environ  # the app leaves the environment as it found it


@pytest.mark.parametrize("switch", ["verbose", "env"])
def test_full_traceback_on_request(tmp_path, monkeypatch, capsys, switch):
    overrides = [f"out_dir={tmp_path}", "num_bodies=3"]
    if switch == "verbose":
        monkeypatch.delenv(FULL_ERROR_ENV, raising=False)
        overrides.append("verbose=true")
    else:
        monkeypatch.setenv(FULL_ERROR_ENV, "1")
    code, err = _run_app(monkeypatch, capsys, _fails, *overrides)
    assert code == 1
    assert any(ln.startswith("Traceback") for ln in err) and "_fails" in "\n".join(err)
    assert err[-1] == "error: num_bodies must be even, got 3"
    assert os.environ.get(FULL_ERROR_ENV) == ("1" if switch == "env" else None)


def test_success_and_system_exit_message(tmp_path, monkeypatch, capsys):
    seen = []
    code, err = _run_app(monkeypatch, capsys, lambda cfg: seen.append(cfg.num_bodies), f"out_dir={tmp_path}",
                         "num_bodies=5")
    assert (code, seen) == (0, [5])

    def stops(cfg):
        raise SystemExit("2 shards could not be written")

    code, err = _run_app(monkeypatch, capsys, stops, f"out_dir={tmp_path}")
    assert code == 1 and err[-1] == "error: 2 shards could not be written"


def test_error_line_folds_messages():
    assert error_line(ValueError("a\n  b")) == "error: a b"
    assert error_line(KeyError("k")) == "error: KeyError: 'k'"
    assert error_line(RuntimeError()) == "error: RuntimeError"


def test_pyproject_lists_every_package():
    """pyproject.toml lists the packages (to map conf/ to bag_conf): the list must match the tree."""
    import tomllib

    from setuptools import find_namespace_packages

    listed = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]
    found = find_namespace_packages(where=str(REPO), include=["bagdata*", "bagtrain*"])
    assert sorted(listed) == sorted(found + ["bag_conf"]), "add new subpackages to [tool.setuptools] packages"


def test_instantiation_error_reports_the_components_own_message():
    from hydra.errors import InstantiationException
    from hydra.utils import instantiate

    with pytest.raises(InstantiationException) as caught:  # Hydra wraps the constructor's ValueError
        instantiate({"_target_": "bagdata.checks.as_int", "value": "abc", "key": "num_samples", "lo": 1})
    assert error_line(caught.value) == "error: num_samples='abc': expected an integer >= 1"


def test_torch_threads_restores_the_callers_count():
    import torch

    before = torch.get_num_threads()
    with torch_threads(1):
        assert torch.get_num_threads() == 1
    assert torch.get_num_threads() == before
    with pytest.raises(RuntimeError), torch_threads(1):
        raise RuntimeError("boom")
    assert torch.get_num_threads() == before


def test_bad_override_is_one_line_naming_the_key(tmp_path):
    """A console command (a fresh process) given an unknown key: exactly one stderr line, status 1."""
    env = {**os.environ, "HF_HUB_OFFLINE": "1"}
    env.pop(FULL_ERROR_ENV, None)
    proc = subprocess.run([sys.executable, "-m", "bagdata.cli.bodies", "num_bodiez=2"], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=120)
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert proc.returncode == 1
    assert len(lines) == 1 and lines[0].startswith("error: ") and "'num_bodiez'" in lines[0], proc.stderr
    assert not (tmp_path / "outputs").exists()  # nothing written where the user stood


#: Run in the installed venv: import each console command ``module:attr``, compose its packaged config.
COMPOSE_EVERY_COMMAND = """
import importlib, sys
from hydra import compose, initialize_config_module
for target in sys.argv[1:]:
    module, attr = target.split(":")
    main = getattr(importlib.import_module(module), attr)
    name = getattr(main, "config_name", None)
    assert name, f"{target} is not a bagdata.cli.app.hydra_app command"
    with initialize_config_module("bag_conf", version_base=None):
        compose(name)
    print(module)
"""

def caller_site_dirs() -> list[str]:
    """The site directories this interpreter installs into and reads: sysconfig's purelib/platlib of
    ``sys.prefix`` (a venv's own site-packages inside a venv, not its base interpreter's), then ``site``'s
    (Debian's dist-packages beside them) and the user site where it is on; existing ones, in order, once each."""
    dirs = [sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"], *site.getsitepackages()]
    if site.ENABLE_USER_SITE:
        dirs.append(site.getusersitepackages())
    return [d for d in dict.fromkeys(dirs) if Path(d).is_dir()]


#: What a wheel is built from (everything pyproject.toml reads).
SOURCES = ("pyproject.toml", "README.md", "bagdata", "bagtrain", "conf")


@pytest.mark.slow
def test_wheel_runs_commands_from_any_directory(tmp_path):
    """Build a wheel, install it with --no-deps into a fresh venv that sees the caller's own packages (torch
    included) through a ``.pth`` file - the caller's interpreter may be the system one, a venv or pyenv - and run
    ``bag-build --cfg job`` and a one-body ``bag-bodies`` from elsewhere."""
    src = tmp_path / "src"
    src.mkdir()
    for name in SOURCES:
        copy = shutil.copytree if (REPO / name).is_dir() else shutil.copy2
        copy(REPO / name, src / name, **({"ignore": shutil.ignore_patterns("__pycache__")}
                                          if (REPO / name).is_dir() else {}))
    wheels = tmp_path / "wheels"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
                    "-w", str(wheels), str(src)], check=True, capture_output=True, timeout=300)
    (wheel,) = wheels.glob("bag_toolkit-*.whl")
    packed = {n for n in zipfile.ZipFile(wheel).namelist() if n.startswith("bag_conf/") and n.endswith(".yaml")}
    assert packed == {"bag_conf/" + p.relative_to(REPO / "conf").as_posix() for p in (REPO / "conf").rglob("*.yaml")}

    env_dir = tmp_path / "venv"
    venv.create(env_dir, system_site_packages=False, with_pip=False)
    py = env_dir / "bin" / "python"
    nested_site = Path(subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                                      check=True, capture_output=True, text=True).stdout.strip())
    # plain path lines: the caller's .pth files (its editable install of this checkout) are not processed there
    (nested_site / "caller_site_packages.pth").write_text("\n".join(caller_site_dirs()) + "\n")
    subprocess.run([sys.executable, "-m", "pip", "--python", str(py), "install", "--no-deps", "--no-index", "-q",
                    str(wheel)], check=True, capture_output=True, timeout=300)

    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "PYOPENGL_PLATFORM": "egl"}
    env.pop(FULL_ERROR_ENV, None)
    env.pop("PYTHONPATH", None)

    def run(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run(args, cwd=elsewhere, env=env, capture_output=True, text=True, timeout=300)

    where = run(str(py), "-c", "import bagdata, bag_conf; print(bagdata.__file__); print(bag_conf.__file__)")
    assert where.returncode == 0, where.stderr
    assert all(Path(p).is_relative_to(env_dir) for p in where.stdout.split()), where.stdout  # not the checkout

    job = run(str(env_dir / "bin" / "bag-build"), "--cfg", "job")
    assert job.returncode == 0, job.stderr
    assert "num_samples:" in job.stdout and "render:" in job.stdout
    # every console command of the wheel is a hydra_app whose packaged config composes (one process)
    wheel_zip = zipfile.ZipFile(wheel)
    entry_points = wheel_zip.read(next(n for n in wheel_zip.namelist() if n.endswith("entry_points.txt"))).decode()
    targets = [ln.split("=")[1].strip() for ln in entry_points.split("[console_scripts]")[1].split("\n[")[0].splitlines()
               if "=" in ln]
    assert {"bagdata.cli.build:main", "bagdata.cli.evaluate:main", "bagtrain.cli.train_mv:main"} <= set(targets)
    composed = run(str(py), "-c", COMPOSE_EVERY_COMMAND, *targets)
    assert composed.returncode == 0, composed.stderr[-3000:]
    assert composed.stdout.split() == [t.split(":")[0] for t in targets]

    out = elsewhere / "bodies"
    made = run(str(env_dir / "bin" / "bag-bodies"), "num_bodies=1", "preview_resolution=32", f"out_dir={out}")
    assert made.returncode == 0, made.stderr
    assert (out / "body_0000.ply").stat().st_size > 0 and (out / "preview.png").exists()

    bad = run(str(env_dir / "bin" / "bag-build"), "num_samplez=1")
    assert bad.returncode == 1 and bad.stderr.strip().splitlines()[-1].startswith("error: ")


def test_spawned_build_workers_keep_warp_off_stdout(tmp_path):
    """``bag-build`` on two spawned workers: its stdout has the job's log lines and none of Warp's start-up or
    module-load lines (each worker takes its parent's Warp log threshold), and both shards are written."""
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1"}
    env.pop("HYDRA_FULL_ERROR", None)
    out = tmp_path / "build"
    proc = subprocess.run([sys.executable, "-m", "bagdata.cli.build", f"out_dir={out}", "num_samples=4",
                           "samples_per_shard=2", "num_workers=2", "render.resolution=32", "test_fraction=0.0",
                           "preview.samples=0", f"hydra.run.dir={tmp_path / 'hydra'}"],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert len(sorted(out.glob("train-*.tar"))) == 2
    assert "built 2 shards" in proc.stdout
    ours = [ln for ln in proc.stdout.splitlines() if "[bagdata.cli.app]" in ln and "Warp " in ln]
    assert len(ours) == 1 and "Warp kernels run on" in ours[0], ours  # the toolkit says it once, in its log
    warp_lines = [ln for ln in proc.stdout.splitlines() if ("Warp " in ln or "load on device" in ln
                  or ln.strip().startswith(("Devices:", "Kernel cache:"))) and ln not in ours]
    assert not warp_lines, warp_lines[:5]
    assert NO_DRIVER_NOTICE not in proc.stderr and "Warp CUDA" not in proc.stderr, proc.stderr[-2000:]


def test_start_warp_captures_the_native_driver_notice_and_logs_one_line(tmp_path):
    """In a fresh process: bare ``warp.init()`` prints whatever its native library prints on stderr (on a machine
    without an NVIDIA driver, the driver notice); ``start_warp`` leaves stderr without it and logs one summary."""
    env = {**os.environ, "HF_HUB_OFFLINE": "1"}
    bare = subprocess.run([sys.executable, "-c", "import warp; warp.config.log_level = warp.LOG_WARNING; warp.init()"],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    script = ("import logging, sys; logging.basicConfig(stream=sys.stdout, level=logging.INFO, format='%(message)s')\n"
              "from bagdata.cli.app import quiet_warp, start_warp\n"
              "quiet_warp(); first = start_warp(); again = start_warp()\n"
              "print('started', first.cuda_devices, again)\n")
    quiet = subprocess.run([sys.executable, "-c", script], cwd=tmp_path, env=env, capture_output=True, text=True,
                           timeout=300)
    assert quiet.returncode == 0, quiet.stderr[-2000:]
    assert NO_DRIVER_NOTICE not in quiet.stderr and "Warp CUDA" not in quiet.stderr, quiet.stderr
    summaries = [ln for ln in quiet.stdout.splitlines() if ln.startswith("Warp ")]
    assert len(summaries) == 1 and ("no NVIDIA driver found" in summaries[0]) == (NO_DRIVER_NOTICE in bare.stderr)
    assert quiet.stdout.splitlines()[-1].endswith(" None")  # a second start reports nothing
    assert "Module " not in quiet.stdout and "initialized" not in quiet.stdout


def test_stderr_lines_of_native_writes_are_captured(capfd):
    from bagdata.cli.app import _stderr_lines_of

    lines = _stderr_lines_of(lambda: os.write(2, b"native line one\n\nline two\n"))
    assert lines == ["native line one", "line two"]
    os.write(2, b"after\n")  # fd 2 is back where it was
    assert capfd.readouterr().err == "after\n"
