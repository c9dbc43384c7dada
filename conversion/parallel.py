"""Per-item work in worker processes with the results in input order (scripted demos, open-loop verification).

Each process builds its worker once (a sim env is slow to make) and then calls it on one item after another.
Processes are spawned, not forked: no MuJoCo or torch state is shared with the parent.
"""

from __future__ import annotations

import itertools
import multiprocessing
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor
from typing import Any

_WORKER: Callable[[Any], Any] | None = None


def _start_worker(make_worker: Callable[[], Callable[[Any], Any]]) -> None:
    global _WORKER
    _WORKER = make_worker()


def _call_worker(item: Any) -> Any:
    return _WORKER(item)


def ordered_map(
    make_worker: Callable[[], Callable[[Any], Any]], items: Iterable[Any], workers: int, queued_per_worker: int = 2
) -> Iterator[Any]:
    """``worker(item)`` for every item of ``items`` (which may be endless), in order, with ``worker = make_worker()``
    built once per process: in this one when ``workers == 1``, else in each of ``workers`` spawned processes, which
    then keep ``queued_per_worker`` items each in flight (``make_worker`` must pickle: a module-level class, or a
    ``functools.partial`` of one). Closing the iterator early cancels the queued items. A worker built in this
    process is closed at the end when it has a ``close()`` method.
    """
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    items = iter(items)
    if workers == 1:
        worker = make_worker()
        try:
            yield from map(worker, items)
        finally:
            if hasattr(worker, "close"):
                worker.close()
        return
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(workers, context, initializer=_start_worker, initargs=(make_worker,)) as pool:
        pending = deque(
            pool.submit(_call_worker, item) for item in itertools.islice(items, queued_per_worker * workers)
        )
        try:
            while pending:
                result = pending.popleft().result()
                pending.extend(pool.submit(_call_worker, item) for item in itertools.islice(items, 1))
                yield result
        finally:
            for future in pending:
                future.cancel()
