"""One Hydra entry point for every console command: packaged configs and one-line errors.

    @hydra_app("build")
    def main(cfg: DictConfig) -> None:
        run(cfg)

Configs come from the installed package ``bag_conf`` (the repository's ``conf/``, shipped in the wheel
by ``pyproject.toml``), so a command runs from any directory however the toolkit was installed. Users edit
``conf/`` in a checkout, or add their own folder with ``--config-dir DIR --config-name NAME`` (a primary
config of theirs whose defaults may name the packaged groups), or replace the whole folder with
``--config-path DIR``.

An exception in the command (or a bad override) ends the run with ONE last line on stderr,
``error: <message>``, and exit status 1. The full traceback is printed when Hydra's documented
``HYDRA_FULL_ERROR=1`` is set or the run is given the override ``verbose=true``.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import os
import sys
import tempfile
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import hydra
import torch
from omegaconf import DictConfig

#: Hydra's search-path address of the packaged configs (``conf/`` in a checkout).
CONFIG_PATH = "pkg://bag_conf"
#: Hydra's documented switch for full tracebacks; honoured here as well.
FULL_ERROR_ENV = "HYDRA_FULL_ERROR"
#: Exceptions whose message says all (others are printed with their type name).
_PLAIN = (ValueError, OSError)
#: What Warp's native library prints on stderr where no NVIDIA driver is installed (Warp then runs on the CPU).
NO_DRIVER_NOTICE = "Could not find or load the NVIDIA CUDA driver"

log = logging.getLogger(__name__)


def error_line(err: BaseException) -> str:
    """The one line ``error: ...`` for an exception (Hydra's composition messages folded onto one line).

    A component's own ``ValueError``/``OSError`` raised while Hydra instantiates it (Hydra wraps it as
    ``Error in call to target ...``) is reported as itself: its message already names the input.
    """
    inner = err.__cause__ or err.__context__
    if type(err).__name__ == "InstantiationException" and isinstance(inner, _PLAIN):
        return error_line(inner)
    lines = [ln.strip() for ln in str(err).splitlines() if ln.strip()]
    cause = err.__cause__
    if type(err).__module__.startswith(("hydra.", "omegaconf.")) and cause is not None and str(cause).strip():
        lines.append(f"({str(cause).strip().splitlines()[0]})")  # e.g. "Key 'x' is not in struct"
    message = " ".join(lines)
    plain = isinstance(err, _PLAIN) or type(err).__module__.startswith(("hydra.", "omegaconf."))
    if not message:
        return f"error: {type(err).__name__}"
    return f"error: {message}" if plain else f"error: {type(err).__name__}: {message}"


def _verbose_requested(cfg: DictConfig | None, argv: list[str]) -> bool:
    """``verbose=true`` in the composed config, or (when composition failed) on the command line."""
    if cfg is not None:
        return bool(cfg.get("verbose", False))
    return any(a.lstrip("+").lower() in ("verbose=true", "verbose=1") for a in argv[1:])


def compose_config(config_name: str, overrides: Sequence[str] = ()) -> DictConfig:
    """The packaged config ``config_name`` (``pkg://bag_conf``) composed with ``overrides``, outside a command.

    For scripts and library users: ``compose_config("bench/penetration", ["bench.num_bodies=4"])`` is what a
    command with that primary config would run with (less its ``hydra:`` node); found however the toolkit was
    installed, never through the working directory.
    """
    from hydra import compose, initialize_config_module

    with initialize_config_module(config_module=CONFIG_PATH.removeprefix("pkg://"), version_base=None):
        return compose(config_name=config_name, overrides=list(overrides))


def hydra_app(config_name: str) -> Callable[[Callable[[DictConfig], Any]], Callable[[], Any]]:
    """Decorator for a console command's ``main(cfg)``; the packaged config ``config_name`` is its primary config.

    Replaces ``@hydra.main(config_path=..., config_name=config_name, version_base=None)``; every Hydra
    command-line feature (overrides, ``--cfg job``, ``-m``, ``--config-dir``) is kept.
    """

    def decorate(task: Callable[[DictConfig], Any]) -> Callable[[], Any]:
        @functools.wraps(task)
        def guarded(cfg: DictConfig) -> Any:
            try:
                start_warp(report=True)  # after Hydra set up logging: the device line goes to the command's log
                return task(cfg)
            except Exception as err:
                raise _TaskError(err, _verbose_requested(cfg, sys.argv)) from err

        hydra_main = hydra.main(config_path=CONFIG_PATH, config_name=config_name, version_base=None)(guarded)

        @functools.wraps(task)
        def main() -> Any:
            previous = os.environ.get(FULL_ERROR_ENV)
            # Hydra prints its own multi-line report unless HYDRA_FULL_ERROR=1; set it for this call only so
            # every error reaches the handler below, then restore what the user had.
            os.environ[FULL_ERROR_ENV] = "1"
            quiet_warp()
            try:
                return hydra_main()
            except SystemExit as stop:
                if isinstance(stop.code, str):  # raise SystemExit("message") inside a command
                    _fail(f"error: {stop.code}", None)
                raise
            except _TaskError as failed:  # the command raised
                _fail(error_line(failed.error), failed.error if (previous == "1" or failed.verbose) else None)
            except Exception as err:  # Hydra could not compose the config (a bad override, a missing file)
                _fail(error_line(err), err if (previous == "1" or _verbose_requested(None, sys.argv)) else None)
            finally:
                if previous is None:
                    os.environ.pop(FULL_ERROR_ENV, None)
                else:
                    os.environ[FULL_ERROR_ENV] = previous

        main.config_name = config_name  # the packaged primary config (introspection, tests)
        return main

    return decorate


@contextlib.contextmanager
def torch_threads(num_threads: int | None):
    """Run a block with ``num_threads`` torch intra-op threads (None: leave it), restoring the caller's count after."""
    if num_threads is None:
        yield
        return
    previous = torch.get_num_threads()
    torch.set_num_threads(int(num_threads))
    try:
        yield
    finally:
        torch.set_num_threads(previous)


def quiet_warp() -> None:
    """Keep Warp's start-up and module-load lines (printed on stdout) out of a command's output.

    Warp logs them at ``LOG_INFO`` through ``warp.config.log_level`` (``warp.config.quiet`` in older
    releases); raising the threshold to warnings leaves a command's stdout its own results and logs."""
    try:
        import warp
    except ImportError:  # pragma: no cover - warp-lang is a dependency
        return
    if hasattr(warp.config, "log_level"):
        warp.config.log_level = getattr(warp, "LOG_WARNING", 30)
    else:  # warp < 1.10
        warp.config.quiet = True


@dataclass(frozen=True)
class WarpStart:
    """How Warp started: its version, its CUDA devices and the lines its native library printed on stderr
    (captured, so a CPU-only machine does not show Warp's driver notice once per process)."""

    version: str
    cuda_devices: int
    native_lines: tuple[str, ...]

    @property
    def summary(self) -> str:
        """One line for the log: the version and where the toolkit's Warp kernels run."""
        cuda = f"{self.cuda_devices} CUDA device(s)" if self.cuda_devices else "no CUDA device"
        driver = " (no NVIDIA driver found)" if any(NO_DRIVER_NOTICE in ln for ln in self.native_lines) else ""
        return (f"Warp {self.version}: {cuda}{driver}; the toolkit's Warp kernels run on the device their "
                f"components are given, cpu by default")


def start_warp(report: bool = True) -> WarpStart | None:
    """Start Warp now with the stderr of its native library captured (:func:`quiet_warp` keeps its Python-side
    start-up lines off stdout; a command runs it first).

    ``report``: log :attr:`WarpStart.summary` once (a command's own log). The driver notice of a machine
    without an NVIDIA driver is dropped; any other captured line is logged as a warning. Returns None where
    Warp had already started in this process (nothing to report) or is not installed."""
    try:
        import warp
    except ImportError:  # pragma: no cover - warp-lang is a dependency
        return None
    if _warp_started(warp):
        return None
    lines = _stderr_lines_of(warp.init)
    start = WarpStart(str(warp.__version__), int(warp.get_cuda_device_count()), tuple(lines))
    if report:
        log.info("%s", start.summary)
    for line in lines:
        if NO_DRIVER_NOTICE not in line:
            log.warning("Warp: %s", line)
    return start


def _warp_started(warp) -> bool:
    """Whether Warp's runtime exists in this process (``warp.init()`` ran)."""
    context = getattr(getattr(warp, "_src", None), "context", None) or getattr(warp, "context", None)
    return getattr(context, "runtime", None) is not None


def _stderr_lines_of(call: Callable[[], Any]) -> list[str]:
    """Run ``call`` with file descriptor 2 (what native code prints to) sent to a temporary file; its lines."""
    sys.stderr.flush()
    try:
        saved = os.dup(2)
    except OSError:  # no stderr at all: nothing to capture
        call()
        return []
    with tempfile.TemporaryFile() as sink:
        os.dup2(sink.fileno(), 2)
        try:
            call()
        finally:
            os.dup2(saved, 2)
            os.close(saved)
        sink.seek(0)
        text = sink.read().decode("utf-8", "replace")
    return [ln.strip() for ln in text.splitlines() if ln.strip()]


class _TaskError(Exception):
    """An exception of the command itself (not of Hydra's composition), and whether its run asked for verbose."""

    def __init__(self, error: Exception, verbose: bool) -> None:
        super().__init__(str(error))
        self.error, self.verbose = error, verbose


def _fail(line: str, err: BaseException | None) -> None:
    """Print the traceback of ``err`` (when given), then the one error line, and exit with status 1.

    Progress bars left open by the failed command are closed first, so none is redrawn after the line."""
    from tqdm import tqdm

    for bar in list(getattr(tqdm, "_instances", ())):
        bar.close()
    if err is not None:
        traceback.print_exception(err)
    sys.stderr.write(line + "\n")
    sys.stderr.flush()
    raise SystemExit(1)
