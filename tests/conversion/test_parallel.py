"""ordered_map: results in input order from one or several processes, endless inputs stopped early."""

from __future__ import annotations

import functools
import itertools
import operator

import pytest

from conversion.parallel import ordered_map

# make_worker() -> partial(mul, 3): a worker that triples its item, built from picklable stdlib parts.
TRIPLER = functools.partial(functools.partial, operator.mul, 3)


@pytest.mark.parametrize("workers", [1, 2])
def test_results_come_in_input_order(workers):
    assert list(ordered_map(TRIPLER, range(11), workers)) == [3 * i for i in range(11)]


def test_an_endless_input_stops_when_the_consumer_does():
    results = ordered_map(TRIPLER, itertools.count(), workers=2, queued_per_worker=3)
    assert list(itertools.islice(results, 4)) == [0, 3, 6, 9]
    results.close()  # cancels the queued items and shuts the pool down


def test_no_workers_is_refused():
    with pytest.raises(ValueError, match="workers must be >= 1, got 0"):
        next(ordered_map(TRIPLER, range(3), workers=0))
