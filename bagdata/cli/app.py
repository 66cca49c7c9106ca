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
import os
import sys
import traceback
from collections.abc import Callable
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


def hydra_app(config_name: str) -> Callable[[Callable[[DictConfig], Any]], Callable[[], Any]]:
    """Decorator for a console command's ``main(cfg)``; the packaged config ``config_name`` is its primary config.

    Replaces ``@hydra.main(config_path=..., config_name=config_name, version_base=None)``; every Hydra
    command-line feature (overrides, ``--cfg job``, ``-m``, ``--config-dir``) is kept.
    """

    def decorate(task: Callable[[DictConfig], Any]) -> Callable[[], Any]:
        @functools.wraps(task)
        def guarded(cfg: DictConfig) -> Any:
            try:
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


class _TaskError(Exception):
    """An exception of the command itself (not of Hydra's composition), and whether its run asked for verbose."""

    def __init__(self, error: Exception, verbose: bool) -> None:
        super().__init__(str(error))
        self.error, self.verbose = error, verbose


def _fail(line: str, err: BaseException | None) -> None:
    """Print the traceback of ``err`` (when given), then the one error line, and exit with status 1."""
    if err is not None:
        traceback.print_exception(err)
    sys.stderr.write(line + "\n")
    sys.stderr.flush()
    raise SystemExit(1)
