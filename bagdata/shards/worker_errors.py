"""DataLoader worker errors as the error the worker raised.

A DataLoader worker's exception reaches the main process as ``Caught ValueError in DataLoader worker
process 0. Original Traceback (most recent call last): ...`` - the worker's whole traceback in the
message, with the real message (``shard ... is truncated ...``) only at its end. The worker's
exception object itself does not cross the process boundary (torch sends its type and the formatted
traceback), so :func:`unwrap_worker_error` rebuilds it: the same type, the message of the last line
of that traceback, chained to the wrapped error (whose traceback ``verbose=true`` still prints).
:class:`ShardLoader` is the readers' DataLoader with that done, so ``num_workers=4`` ends a run with
the same one line as ``num_workers=0``.
"""

from __future__ import annotations

import re
from collections.abc import Iterator

import webdataset as wds

_WRAPPED = re.compile(r"^Caught (?P<name>\w+) in DataLoader worker process \d+\.\nOriginal Traceback", re.S)


def unwrap_worker_error(err: BaseException) -> BaseException | None:
    """The exception a DataLoader worker raised, rebuilt from torch's wrapped one ``err`` (None when
    ``err`` is not such a wrapper, or its type cannot be rebuilt from a message)."""
    text = err.args[0] if len(err.args) == 1 and isinstance(err.args[0], str) else ""
    found = _WRAPPED.match(text)
    if found is None or type(err).__name__ != found["name"]:
        return None
    lines = text.rstrip("\n").splitlines()
    head = re.compile(rf"^(?:[\w.]+\.)?{re.escape(found['name'])}: ?")
    for i in range(len(lines) - 1, 0, -1):  # the last exception line of the traceback, and what follows it
        if head.match(lines[i]):
            message = "\n".join([head.sub("", lines[i], count=1), *lines[i + 1:]])
            try:
                return type(err)(message)
            except Exception:  # noqa: BLE001 - a type that takes other arguments: leave it wrapped
                return None
    return None


class ShardLoader(wds.WebLoader):
    """``webdataset.WebLoader`` whose iteration raises a worker's error unwrapped (:func:`unwrap_worker_error`)."""

    def __iter__(self) -> Iterator:
        it = super().__iter__()
        while True:
            try:
                batch = next(it)
            except StopIteration:
                return
            except Exception as err:
                plain = unwrap_worker_error(err)
                if plain is None:
                    raise
                raise plain from err
            yield batch
