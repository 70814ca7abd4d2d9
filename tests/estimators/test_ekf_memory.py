"""The EKF's memory-saving paths against independent references: the in-place RTS pass against
the numpy/filterpy one, the on-the-fly speed-over-ground tables and NEES against J P J^T
written out with numpy."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from amr_tool.estimators import ekf
from amr_tool.estimators.ekf import EkfOptions, State


def _prepared(make_run: Any, duration_s: float) -> tuple[Any, ekf.PreparedInputs]:
    run = make_run(seed=4, duration_s=duration_s, radius_error=1.01, track_error=0.99)
    i = run.inputs
    prep = ekf.prepare(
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


def test_in_place_smoother_equals_the_reference_smoother(make_run: Any) -> None:
    _, prep = _prepared(make_run, 20.0)
    ref = ekf.run_reference(prep.events, prep.setup)
    s_ref = ekf.rts_smooth_reference(ref, prep.setup)
    fast = ekf.run_compiled(prep.events, prep.setup)
    x_id, P_id = id(fast.x), id(fast.P)
    s = ekf.rts_smooth(fast, prep.setup, overwrite=True)
    assert id(s.x) == x_id and id(s.P) == P_id  # no copy was made
    np.testing.assert_allclose(s.x, s_ref.x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(s.P, s_ref.P, rtol=0, atol=1e-9)


def test_metres_frame_and_nees_equal_the_numpy_transform(make_run: Any) -> None:
    run, prep = _prepared(make_run, 20.0)
    setup = prep.setup
    f = ekf.run_compiled(prep.events, setup)
    ik = setup.travel_scale_idx
    xm, Pm = _metres_numpy(f.x, f.P, ik)
    table = ekf.metres_frame(f.t_ns, f.x, f.P, setup)
    for i, s in enumerate(setup.states):
        name = s.name.lower()
        want = ekf.wrap_angle(xm[:, i]) if s == State.YAW_RAD else xm[:, i]
        np.testing.assert_allclose(table[name], want, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(
            table[f"{name}_std"], np.sqrt(np.maximum(Pm[:, i, i], 0.0)), rtol=1e-12, atol=1e-15
        )
    np.testing.assert_array_equal(table["cov_x_m_yaw_rad"], f.P[:, State.X_M, State.YAW_RAD])
    assert table["t_ns"].dtype == np.int64
    np.testing.assert_array_equal(table["t_ns"], f.t_ns)
    # the speed's std really changed: k v, not v (k's prior is 3 %)
    assert not np.allclose(table["v_mps_std"], np.sqrt(f.P[:, State.V_MPS, State.V_MPS]))

    truth = ekf.truth_on(f.t_ns, run.inputs.true_odom)
    comps = (State.X_M, State.Y_M, State.YAW_RAD, State.V_MPS, State.OMEGA_RADPS)
    got = ekf.nees_in_metres(f.x, f.P, truth, comps, setup)
    idx = [int(c) for c in comps]
    err = xm[:, idx] - truth
    err[:, 2] = ekf.wrap_angle(err[:, 2])
    ok = np.isfinite(err).all(axis=1)
    assert ok.sum() > 0.9 * len(ok)
    sub = Pm[ok][:, idx][:, :, idx]
    want = np.einsum("ni,ni->n", err[ok], np.linalg.solve(sub, err[ok][:, :, None])[:, :, 0])
    np.testing.assert_allclose(got[ok], want, rtol=1e-8)
    assert np.isnan(got[~ok]).all()


@pytest.mark.parametrize("compiled", [True, False])
def test_run_tables_are_the_runs_in_metres(make_run: Any, compiled: bool) -> None:
    """ekf.run's filter and smoother tables against the runs converted with numpy."""
    run, prep = _prepared(make_run, 10.0)
    result = ekf.run(run.inputs, options=EkfOptions(), compiled=compiled)
    f = ekf.run_reference(prep.events, prep.setup)
    s = ekf.rts_smooth_reference(f, prep.setup)
    ik = prep.setup.travel_scale_idx
    for table, r in ((result.tables()["filter"], f), (result.tables()["smoother"], s)):
        xm, Pm = _metres_numpy(r.x, r.P, ik)
        np.testing.assert_allclose(table["v_mps"], xm[:, State.V_MPS], rtol=0, atol=1e-9)
        np.testing.assert_allclose(
            table["v_mps_std"], np.sqrt(Pm[:, State.V_MPS, State.V_MPS]), rtol=0, atol=1e-9
        )
        np.testing.assert_allclose(table["x_m"], xm[:, State.X_M], rtol=0, atol=1e-9)
        assert np.isfinite(table["nees"]).mean() > 0.9
    final = result.to_metrics()["final_state"]
    assert final["v_mps"] == pytest.approx(f.x[-1, State.V_MPS] * f.x[-1, ik], abs=1e-9)


@pytest.fixture(scope="module")
def whole_run(make_run: Any) -> dict[str, Any]:
    """The whole-log compiled filter + smoother (checked against filterpy in test_ekf.py) as
    tables and NEES: what run_lean must reproduce."""
    run, prep = _prepared(make_run, 10.0)
    setup = prep.setup
    f = ekf.run_compiled(prep.events, setup)
    truth = ekf.truth_on(f.t_ns, run.inputs.true_odom)
    comps = (State.X_M, State.Y_M, State.YAW_RAD)
    want_f = ekf.metres_frame(f.t_ns, f.x, f.P, setup)
    want_nees_f = ekf.nees_in_metres(f.x, f.P, truth, comps, setup)
    s = ekf.rts_smooth(f, setup)
    want_s = ekf.metres_frame(s.t_ns, s.x, s.P, setup)
    want_nees_s = ekf.nees_in_metres(s.x, s.P, truth, comps, setup)
    return {
        "prep": prep,
        "filter": f,
        "truth": truth,
        "comps": comps,
        "tables": (want_f, want_s),
        "nees": (want_nees_f, want_nees_s),
    }


# Block sizes: 257 and 273 (block edges, a short last block; an even and an odd number of
# blocks, so the two-thread pipeline ends on either buffer), one block holding every event
# exactly, and one longer than the log (a single short block).
@pytest.mark.parametrize("block", [257, 273, "N", "N+1"])
def test_blocked_run_equals_the_whole_run(whole_run: dict[str, Any], block: int | str) -> None:
    """run_lean (checkpointed blocks, re-run filter, in-place smoothing per block, on one and
    on two threads) against the whole-log filter + smoother it replaces. Not bit for bit:
    filter_loop's inlined copy of filter_range is optimised differently by LLVM (last-ulp
    differences, ~1e-16 absolute on P). One thread and two give the same bits (each block's
    arithmetic is the same, only the order the blocks are worked on differs)."""
    prep, f = whole_run["prep"], whole_run["filter"]
    truth, comps = whole_run["truth"], whole_run["comps"]
    want_f, want_s = whole_run["tables"]
    want_nees_f, want_nees_s = whole_run["nees"]
    N = len(prep.events)
    size = {"N": N, "N+1": N + 1}.get(str(block), block)
    assert isinstance(size, int)
    blocks = -(-N // size)
    assert N > 10 * 257 and (size >= N or (N % size != 0 and blocks > 2))
    assert blocks % 2 == {257: 0, 273: 1}.get(size, 1)
    runs = {
        threads: ekf.run_lean(prep.events, prep.setup, truth, comps, block=size, threads=threads)
        for threads in (1, 2)
    }
    cols = [c for c in want_f.columns if c != "t_ns"]
    tight = {"rtol": 0, "atol": 1e-12}
    for lean in runs.values():
        np.testing.assert_allclose(lean.filter_block.T, want_f[cols].to_numpy(), **tight)
        np.testing.assert_allclose(lean.smoother_block.T, want_s[cols].to_numpy(), **tight)
        np.testing.assert_allclose(lean.nees_filter, want_nees_f, rtol=1e-9)
        np.testing.assert_allclose(lean.nees_smoother, want_nees_s, rtol=1e-9)
        np.testing.assert_allclose(lean.nis, f.nis, rtol=1e-9)
        np.testing.assert_array_equal(lean.accepted, f.accepted)
        np.testing.assert_array_equal(lean.dt_s, f.dt_s)
    one, two = runs[1], runs[2]
    for name in ("filter_block", "smoother_block", "nees_filter", "nees_smoother", "nis"):
        np.testing.assert_array_equal(getattr(one, name), getattr(two, name))
    np.testing.assert_array_equal(one.final_x, two.final_x)
    # Without truth: the same tables, no NEES.
    plain = ekf.run_lean(prep.events, prep.setup, block=size)
    assert plain.nees_filter is None and plain.nees_smoother is None
    np.testing.assert_array_equal(plain.filter_block, two.filter_block)
    np.testing.assert_array_equal(plain.smoother_block, two.smoother_block)
