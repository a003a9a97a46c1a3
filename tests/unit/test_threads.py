"""numba thread count per call and GIL release of the kernels (issue 13)."""

from __future__ import annotations

import threading

import numba
import numpy as np
import pytest
from numba.core.registry import CPUDispatcher

import pipeline._hmm_kernels as hk
import pipeline.distance as dist
import pipeline.dtw as dtw_mod
from pipeline.errors import ParameterError
from pipeline.hmm import log_evidence_inverse, transition_gaussian, viterbi
from pipeline.threads import numba_threads, resolve_threads


def _kernels(module):
    return [v for v in vars(module).values() if isinstance(v, CPUDispatcher)]


@pytest.mark.parametrize("module", [hk, dist, dtw_mod], ids=lambda m: m.__name__)
def test_every_kernel_releases_the_gil(module):
    ks = _kernels(module)
    assert ks
    held = [k.py_func.__name__ for k in ks if not k.targetoptions.get("nogil")]
    assert not held, f"kernels holding the GIL: {held}"


def test_numba_threads_sets_and_restores():
    before = numba.get_num_threads()
    with numba_threads(1) as n:
        assert n == 1 and numba.get_num_threads() == 1
    assert numba.get_num_threads() == before
    with pytest.raises(RuntimeError), numba_threads(1):
        raise RuntimeError("boom")
    assert numba.get_num_threads() == before


def test_resolve_threads():
    assert resolve_threads(None) == numba.get_num_threads()
    assert resolve_threads(10_000) == numba.config.NUMBA_NUM_THREADS
    for bad in (0, -1, 1.5, True, "2"):
        with pytest.raises(ParameterError, match="n_threads"):
            resolve_threads(bad)


def test_setting_is_local_to_the_python_thread():
    seen = {}

    def work():
        with numba_threads(1):
            seen["inner"] = numba.get_num_threads()

    before = numba.get_num_threads()
    t = threading.Thread(target=work)
    t.start()
    t.join()
    assert seen["inner"] == 1 and numba.get_num_threads() == before


def test_kernels_in_two_threads_agree(rng):
    D = rng.uniform(0.1, 10, size=(300, 400))
    band = transition_gaussian(300, sigma2=2.0, floor=1e-3)
    le = log_evidence_inverse(D)
    want = viterbi(le, band)[0]
    out = [None, None]

    def work(i):
        with numba_threads(1):
            out[i] = viterbi(le, band)[0]

    ts = [threading.Thread(target=work, args=(i,)) for i in range(2)]
    for t in ts:
        t.start()
    for t in ts:
        t.join()
    for o in out:
        np.testing.assert_array_equal(o, want)
