"""DDS domain ids of the tests: one place that hands them out.

Every pytest process owns a block of domain ids that no other process of the same run uses:
with pytest-xdist (.ci/test.sh) worker gwN of M owns the N-th of M equal parts of 1..232
(Fast DDS's largest domain is 232), a run without workers the whole range. Inside its block a
process starts at a random base, so that two runs on one machine (a developer's and CI's)
rarely meet, and a test module takes fixed slots above it: `domain(k)` for k < SLOTS. Slot 0
is the session's domain (ROS_DOMAIN_ID, inherited by every node a test starts without a
domain of its own).
"""
from __future__ import annotations

import os
import random
import zlib

MAX_DOMAIN_ID = 232
SLOTS = 60      # slots a process may use: 0 session, 1-19 modules, 20-49 per test, 50-59 bench


def _block() -> tuple[int, int]:
    """First and last domain id of this process's block: CDPM_TWIN_TEST_DOMAINS=FIRST-LAST
    confines a run to FIRST..LAST (two runs side by side on one machine), split as above."""
    first, last = 1, MAX_DOMAIN_ID
    confined = os.environ.get('CDPM_TWIN_TEST_DOMAINS', '')
    if confined:
        try:
            first, last = (int(word) for word in confined.split('-'))
        except ValueError:
            raise RuntimeError(f'CDPM_TWIN_TEST_DOMAINS={confined!r} is not FIRST-LAST') from None
        if not 1 <= first <= last <= MAX_DOMAIN_ID:
            raise RuntimeError(f'CDPM_TWIN_TEST_DOMAINS={confined!r} is not inside '
                               f'1-{MAX_DOMAIN_ID}')
    worker = os.environ.get('PYTEST_XDIST_WORKER', '')
    count = int(os.environ.get('PYTEST_XDIST_WORKER_COUNT', '1') or 1)
    index = int(worker[2:]) if worker.startswith('gw') and worker[2:].isdigit() else 0
    size = (last - first + 1) // max(count, 1)
    return first + index * size, first + index * size + size - 1


def _choose_base() -> int:
    first, last = _block()
    if last - first + 1 < SLOTS:
        raise RuntimeError(f'domain block {first}..{last} has fewer than {SLOTS} ids: '
                           'too many xdist workers')
    return random.SystemRandom().randint(first, last - SLOTS + 1)


# chosen in each process anew (an xdist worker inherits its controller's environment, so
# nothing of this may come from there); nodes get their domain as ROS_DOMAIN_ID
_BASE = _choose_base()


def domain(slot: int) -> int:
    """The domain id of `slot` (0 <= slot < SLOTS) in this process's block."""
    if not 0 <= slot < SLOTS:
        raise ValueError(f'domain slot {slot} is not in 0..{SLOTS - 1}')
    return _BASE + slot


def per_test_domain(test_name: str) -> int:
    """A domain of its own for a test (slots 20-49 by the test's name, stable across runs): a
    test that kills nodes leaves no stale endpoint in the next test's domain."""
    return domain(20 + zlib.crc32(test_name.encode()) % 30)
