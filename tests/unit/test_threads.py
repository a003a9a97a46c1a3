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


def test_serial_twins_give_the_parallel_kernels_bits_and_are_picked_on_one_thread(rng):
    """A night's worker (one numba thread) calls each top-level parallel kernel's serial twin,
    compiled in a third of the time; its numbers are the parallel kernel's, bit for bit."""
    from pipeline.threads import _TWINS, threaded

    pairs = [(k, _TWINS[k]) for k in (hk._evidence_kernel, dist._quaternion_kernel, dist._quaternion_band_kernel)]
    for kernel, twin in pairs:
        assert kernel.targetoptions.get("parallel") and not twin.targetoptions.get("parallel")
        assert twin.py_func.__code__ is kernel.py_func.__code__ and twin.py_func.__qualname__.endswith("_serial")
        with numba_threads(1):
            assert threaded(kernel) is twin
        if numba.config.NUMBA_NUM_THREADS > 1:
            with numba_threads(2):
                assert threaded(kernel) is kernel

    def unit(x):
        return x / np.linalg.norm(x, axis=-1, keepdims=True)

    D = rng.uniform(0.0, 50.0, size=(37, 300)).astype(np.float32)
    tmpl = unit(rng.normal(size=(37, 6, 4)))
    ex = unit(rng.normal(size=(300, 6, 4)))
    w = rng.uniform(0.0, 2.0, size=6)
    w[2] = 0.0
    lo = np.minimum(np.arange(300) // 10, 37 - 9).astype(np.int64)
    calls = [
        *[(pairs[0], (D, kind, 1e-3, 2.5, log, np.empty((37, 300), np.float32))) for kind in (0, 1) for log in (False, True)],
        (pairs[1], (tmpl, np.ascontiguousarray(ex.transpose(1, 2, 0)), w, np.empty((37, 300)))),
        (pairs[2], (np.ascontiguousarray(tmpl.transpose(1, 2, 0)), ex, w, lo, np.empty((300, 9)))),
    ]
    for (kernel, twin), args in calls:
        a, b = args[-1], np.empty_like(args[-1])
        kernel(*args)
        twin(*args[:-1], b)
        assert a.tobytes() == b.tobytes(), kernel.py_func.__name__


def test_the_per_step_kernels_serial_twins_call_no_parallel_kernel_and_give_the_threaded_bits(rng):
    """Where a decode does not thread its steps it calls the serial twins of the per-step kernels,
    whose calls lead to no parallel=True kernel (a night's worker compiles none of them); the
    paths, log probabilities and filter outputs are the threaded decode's, bit for bit."""
    from pipeline.hmm import _use_threads, forward_filter, forward_viterbi, viterbi
    from pipeline.threads import _TWINS

    chain = {"_ff_run": "_ff_block", "_ff_block": "_band_matvec", "_band_matvec": "_matvec_parallel",
             "_viterbi_run": "_vit_block", "_vit_block": "_viterbi_step", "_viterbi_step": "_vit_parallel"}  # fmt: skip
    for kernel, callee in chain.items():
        assert _TWINS[getattr(hk, kernel)].py_func.__globals__[callee] is _TWINS[getattr(hk, callee)], kernel
    for kernel in ("_matvec_parallel", "_vit_parallel"):
        assert not _TWINS[getattr(hk, kernel)].targetoptions.get("parallel")

    n, m = 10000, 60
    D = rng.uniform(0.1, 10, size=(n, m))
    band = transition_gaussian(n, sigma2=20.0, floor=1e-3)
    assert _use_threads(band, True) and not _use_threads(band, False)  # big enough to thread its steps
    le = log_evidence_inverse(D)
    with numba_threads(2):
        threaded_vit, serial_vit = viterbi(le, band, threads=True), viterbi(le, band, threads=False)
        threaded_ff, serial_ff = forward_filter(np.exp(le), band, threads=True), forward_filter(np.exp(le), band, threads=False)
        threaded_fv = forward_viterbi(D.astype(np.float32), band, threads=True)
        serial_fv = forward_viterbi(D.astype(np.float32), band, threads=False)
    assert threaded_vit[0].tobytes() == serial_vit[0].tobytes() and threaded_vit[1] == serial_vit[1]
    for a, b in ((threaded_ff, serial_ff), (threaded_fv.filter, serial_fv.filter)):
        for field in ("filtered_path", "max_probability", "confidence"):
            assert getattr(a, field).tobytes() == getattr(b, field).tobytes(), field
    assert threaded_fv.viterbi_path.tobytes() == serial_fv.viterbi_path.tobytes()
