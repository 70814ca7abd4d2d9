"""The EKF as `run` computes it, against independent references: the speed-over-ground tables
and NEES against J P J^T and a solve written out with numpy over the filterpy runs, and the
checkpointed blocks of `run_lean` against one block holding the whole log."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from amr_tool.datasets.frames import wrap_rad
from amr_tool.estimators import ekf, ekf_prepare, ekf_reference
from amr_tool.estimators.ekf import EkfImplementation
from amr_tool.estimators.ekf_compiled import State
from amr_tool.estimators.ekf_options import EkfOptions


def _prepared(make_run: Any, duration_s: float) -> tuple[Any, ekf_prepare.PreparedInputs]:
    run = make_run(seed=4, duration_s=duration_s, radius_error=1.01, track_error=0.99)
    i = run.inputs
    prep = ekf_prepare.prepare(
        robot=i.robot,
        joint_states=i.joint_states,
        imu=i.imu,
        wheel_odom=None,
        options=EkfOptions(),  # radius scale "unobserved": the speed conversion is active
    )
    assert prep.setup.travel_scale_idx >= 0
    return run, prep


def _metres_numpy(x: np.ndarray, P: np.ndarray, ik: int) -> tuple[np.ndarray, np.ndarray]:
    """J P J^T per event with numpy matmul, J = d(.., k v, ..)/d(.., v, .., k, ..)."""
    n = x.shape[1]
    J = np.broadcast_to(np.eye(n), (x.shape[0], n, n)).copy()
    J[:, State.V_MPS, State.V_MPS] = x[:, ik]
    J[:, State.V_MPS, ik] = x[:, State.V_MPS]
    xm = x.copy()
    xm[:, State.V_MPS] = x[:, State.V_MPS] * x[:, ik]
    return xm, J @ P @ np.swapaxes(J, 1, 2)


def _nees_numpy(
    xm: np.ndarray, Pm: np.ndarray, truth: np.ndarray, comps: tuple[State, ...]
) -> np.ndarray:
    """NEES of the converted states over comps (truth columns: the first five states')."""
    idx = [int(c) for c in comps]
    err = xm[:, idx] - truth[:, idx]
    err[:, idx.index(State.YAW_RAD)] = wrap_rad(err[:, idx.index(State.YAW_RAD)])
    out = np.full(len(err), np.nan)
    ok = np.isfinite(err).all(axis=1)
    sub = Pm[ok][:, idx][:, :, idx]
    out[ok] = np.einsum("ni,ni->n", err[ok], np.linalg.solve(sub, err[ok][:, :, None])[:, :, 0])
    return out


@pytest.fixture(scope="module")
def reference(make_run: Any) -> dict[str, Any]:
    """A 10 s run's filterpy filter and numpy smoother, converted with numpy."""
    run, prep = _prepared(make_run, 10.0)
    f = ekf_reference.run_reference(prep.events, prep.setup)
    s = ekf_reference.rts_smooth_reference(f, prep.setup)
    ik = prep.setup.travel_scale_idx
    truth = ekf.truth_on(f.t_ns, run.inputs.true_odom)
    return {"run": run, "prep": prep, "filter": f, "smoother": s, "truth": truth, "ik": ik}


def test_reference_tables_and_nees_are_the_runs_in_metres(reference: dict[str, Any]) -> None:
    """`reference_runs` (the summary kernel over whole runs) against numpy."""
    prep, truth = reference["prep"], reference["truth"]
    setup = prep.setup
    comps = (State.X_M, State.Y_M, State.YAW_RAD, State.V_MPS, State.OMEGA_RADPS)
    runs = ekf.reference_runs(prep.events, setup, truth, comps)
    n = setup.n
    for block, nees, r in (
        (runs.filter_block, runs.nees_filter, reference["filter"]),
        (runs.smoother_block, runs.nees_smoother, reference["smoother"]),
    ):
        xm, Pm = _metres_numpy(r.x, r.P, reference["ik"])
        for i in range(n):
            np.testing.assert_allclose(block[i], xm[:, i], rtol=1e-12, atol=1e-15)
            std = np.sqrt(np.maximum(Pm[:, i, i], 0.0))
            np.testing.assert_allclose(block[n + i], std, rtol=1e-12, atol=1e-15)
        pose = ((State.X_M, State.Y_M), (State.X_M, State.YAW_RAD), (State.Y_M, State.YAW_RAD))
        for j, (a, b) in enumerate(pose):
            np.testing.assert_array_equal(block[2 * n + j], r.P[:, a, b])
        # the speed's std really changed: k v, not v (k's prior is 3 %)
        assert not np.allclose(block[n + State.V_MPS], np.sqrt(r.P[:, State.V_MPS, State.V_MPS]))
        want_nees = _nees_numpy(xm, Pm, truth, comps)
        ok = np.isfinite(want_nees)
        assert ok.sum() > 0.9 * len(ok)
        assert nees is not None
        np.testing.assert_allclose(nees[ok], want_nees[ok], rtol=1e-8)
        assert np.isnan(nees[~ok]).all()
    np.testing.assert_array_equal(runs.nis, reference["filter"].nis)
    np.testing.assert_array_equal(runs.accepted, reference["filter"].accepted)


@pytest.mark.parametrize("implementation", list(EkfImplementation))
def test_run_tables_are_the_runs_in_metres(
    reference: dict[str, Any], implementation: EkfImplementation
) -> None:
    """ekf.run's filter and smoother tables against the filterpy runs converted with numpy."""
    result = ekf.run(reference["run"].inputs, options=EkfOptions(), implementation=implementation)
    ik = reference["ik"]
    for table, r in (
        (result.tables()["filter"], reference["filter"]),
        (result.tables()["smoother"], reference["smoother"]),
    ):
        xm, Pm = _metres_numpy(r.x, r.P, ik)
        np.testing.assert_array_equal(table["t_ns"], r.t_ns)
        assert table["t_ns"].dtype == np.int64
        np.testing.assert_allclose(table["v_mps"], xm[:, State.V_MPS], rtol=0, atol=1e-9)
        np.testing.assert_allclose(
            table["v_mps_std"], np.sqrt(Pm[:, State.V_MPS, State.V_MPS]), rtol=0, atol=1e-9
        )
        np.testing.assert_allclose(table["x_m"], xm[:, State.X_M], rtol=0, atol=1e-9)
        yaw = wrap_rad(xm[:, State.YAW_RAD])
        np.testing.assert_allclose(table["yaw_rad"], yaw, rtol=0, atol=1e-9)
        assert np.isfinite(table["nees"]).mean() > 0.9
    final = result.to_metrics()["final_state"]
    f = reference["filter"]
    assert final["v_mps"] == pytest.approx(f.x[-1, State.V_MPS] * f.x[-1, ik], abs=1e-9)


# Block sizes: 257 and 273 (block edges, a short last block; an even and an odd number of
# blocks, so the two-thread pipeline ends on either buffer), one block holding every event
# exactly, and one longer than the log (a single short block).
@pytest.mark.parametrize("block", [257, 273, "N", "N+1"])
def test_blocked_run_equals_the_whole_run(reference: dict[str, Any], block: int | str) -> None:
    """run_lean in checkpointed blocks (re-run filter, in-place smoothing per block), on one
    and on two threads, against one block holding the whole log (which
    test_run_tables_are_the_runs_in_metres checks against filterpy): the same kernels on the
    same numbers, so the same bits."""
    prep, truth = reference["prep"], reference["truth"]
    comps = (State.X_M, State.Y_M, State.YAW_RAD)
    N = len(prep.events)
    size = {"N": N, "N+1": N + 1}.get(str(block), block)
    assert isinstance(size, int)
    blocks = -(-N // size)
    assert N > 10 * 257 and (size >= N or (N % size != 0 and blocks > 2))
    assert blocks % 2 == {257: 0, 273: 1}.get(size, 1)
    whole = ekf.run_lean(prep.events, prep.setup, truth, comps, block=N + 1, threads=1)
    names = ("filter_block", "smoother_block", "nees_filter", "nees_smoother", "nis", "dt_s")
    for threads in (1, 2):
        lean = ekf.run_lean(prep.events, prep.setup, truth, comps, block=size, threads=threads)
        for name in (*names, "accepted", "final_x"):
            np.testing.assert_array_equal(getattr(lean, name), getattr(whole, name), err_msg=name)
    # Without truth: the same tables, no NEES.
    plain = ekf.run_lean(prep.events, prep.setup, block=size)
    assert plain.nees_filter is None and plain.nees_smoother is None
    np.testing.assert_array_equal(plain.filter_block, whole.filter_block)
    np.testing.assert_array_equal(plain.smoother_block, whole.smoother_block)
