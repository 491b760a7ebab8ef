"""Shared plumbing of the Hydra entry points: config path, output directory, user errors."""

from __future__ import annotations

import functools
import os
import sys
import traceback
from collections.abc import Callable
from pathlib import Path

from sdqn_torchrl.config import register_configs

#: The shipped configs live inside the package (``sdqn_torchrl/conf``, in the wheel too), so every
#: app works from any directory, installed or editable; the repository's top-level ``conf/`` is
#: a symlink to it. Users add their own config folders with ``hydra.searchpath=[file://...]``.
CONFIG_PATH = str(Path(__file__).resolve().parents[1] / "conf")

register_configs()


def output_dir() -> Path:
    from hydra.core.hydra_config import HydraConfig

    return Path(HydraConfig.get().runtime.output_dir)


#: exit status of a run stopped by a user error (argparse's convention; Hydra's own
#: configuration errors - unknown key, wrong type, unknown preset - exit with 1)
USER_ERROR_EXIT = 2
_PACKAGE = str(Path(__file__).resolve().parents[1])


def is_user_error(err: BaseException) -> bool:
    """Whether ``err`` was raised on purpose by a validation in this package.

    That is: its innermost frame is a ``raise ...(...)`` statement in a ``sdqn_torchrl`` file
    (every bad-input check in the package raises with a message naming the problem and the
    fix). Anything raised elsewhere (torch, Python itself, an ``assert``) is a bug and keeps its
    traceback.
    """
    if isinstance(err, (AssertionError, NotImplementedError)) or not isinstance(err, Exception):
        return False
    frames = traceback.extract_tb(err.__traceback__)
    if not frames:
        return False
    last = frames[-1]
    line = (last.line or "").strip()
    return (
        str(Path(last.filename).resolve()).startswith(_PACKAGE)
        and line.startswith("raise ")
        and line != "raise"
    )


def _message(err: BaseException) -> str:
    if isinstance(err, KeyError) and len(err.args) == 1:
        return str(err.args[0])  # KeyError's str() adds quotes
    return str(err)


def user_errors(prog: str) -> Callable[[Callable], Callable]:
    """Decorate a Hydra task function: a user error prints one line and exits with status 2.

    ``raise SystemExit("message")`` inside the app is treated the same way. Bugs keep their
    traceback (Hydra prints it). ``HYDRA_FULL_ERROR=1`` shows the traceback of
    user errors too.

    >>> @user_errors("demo")
    ... def main(cfg):
    ...     raise ValueError("k must be > 0, got -1")  # a validation in the package
    """

    def decorate(task: Callable) -> Callable:
        @functools.wraps(task)
        def wrapped(*args, **kwargs):
            try:
                return task(*args, **kwargs)
            except SystemExit as stop:
                if not isinstance(stop.code, str):
                    raise
                # ``raise SystemExit("message")`` in an app: a user error too, same format
                print(f"{prog}: error: {stop.code}", file=sys.stderr, flush=True)
                sys.exit(USER_ERROR_EXIT)
            except Exception as err:
                if os.environ.get("HYDRA_FULL_ERROR") == "1" or not is_user_error(err):
                    raise
                print(f"{prog}: error: {_message(err)}", file=sys.stderr, flush=True)
                sys.exit(USER_ERROR_EXIT)

        return wrapped

    return decorate
