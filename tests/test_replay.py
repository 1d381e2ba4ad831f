"""Replay sets: recording, the npz round trip (bit for bit), errors, the shipped ACC set."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from ptzcbf_bench.bench.replay import (
    FORMAT,
    PROVENANCE_COLUMNS,
    ReplaySet,
    load_replay,
    record,
    save_replay,
    select_steps,
)
from ptzcbf_bench.engine.run import run_case
from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.model.qp import QP

SHIPPED = Path(__file__).resolve().parents[1] / "benchmarks" / "data" / "acc_seed_small.npz"


def _same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


@pytest.fixture(scope="module")
def recorded() -> ReplaySet:
    """acc_seed_4_2 at v_f0 = 30 over 0.6 s: 61 QPs, the stability row on and (later) off."""
    return record("acc_seed_4_2", overrides={"v_f0": 30.0, "horizon": 0.6})


def _two_structures() -> ReplaySet:
    qa = QP(np.diag([2.0, 1.0]), [1.0, -1.0], [[1.0, 1.0]], [np.inf], ("x", "y"), ("r",))
    qb = QP(np.array([[4.0]]), [0.5], [[1.0], [-1.0]], [1.0, 2.0], ("u",), ("up", "down"))
    prov = pd.DataFrame({"name": ["a", "b"], "scenario": ["s", "s"], "step": [0, 1], "t": [0.0, 0.1]})
    return ReplaySet([qa, qb], ["a", "b"], prov, {"note": "hand-made"})


def test_record_provenance(recorded: ReplaySet) -> None:
    assert len(recorded) == 61
    prov = recorded.provenance
    assert list(prov.columns) == ["name", *PROVENANCE_COLUMNS]
    assert set(prov["scenario"]) == {"acc_seed_4_2"}
    assert set(prov["solver"]) == {"quadprog"}
    assert set(prov["method"]) == {"pt_zcbf"}
    np.testing.assert_array_equal(prov["step"], np.arange(61))
    np.testing.assert_allclose(prov["t"], np.arange(61) * 0.01)
    assert recorded.names[5] == "acc_seed_4_2/v_f0=30/quadprog/k=00005"
    assert "numpy" in recorded.meta["versions"]
    assert recorded.meta["recorded"][0]["solver"] == "quadprog"


def test_round_trip_is_exact(recorded: ReplaySet, tmp_path: Path) -> None:
    path = save_replay(recorded, tmp_path / "r.npz")
    back = load_replay(path)
    assert back.names == recorded.names
    assert back.meta == recorded.meta
    for a, b in zip(recorded.qps, back.qps):
        for key in ("H", "q", "A", "b"):
            assert _same_bits(np.asarray(getattr(a, key)), np.asarray(getattr(b, key))), key
        assert a.var_names == b.var_names
        assert a.row_names == b.row_names
    pd.testing.assert_frame_equal(back.provenance, recorded.provenance, check_dtype=False)
    for col in ("t", "h_g", "h_s"):
        assert _same_bits(back.provenance[col].to_numpy(), recorded.provenance[col].to_numpy())


def test_round_trip_keeps_inf_and_several_structures(tmp_path: Path) -> None:
    rs = _two_structures()
    back = load_replay(save_replay(rs, tmp_path / "two.npz"))
    assert back.names == ["a", "b"]
    assert back.qps[0].b[0] == np.inf
    assert back.qps[1].var_names == ("u",)
    assert back.qps[1].row_names == ("up", "down")
    np.testing.assert_array_equal(back.qps[1].b, [1.0, 2.0])
    assert back.provenance["step"].tolist() == [0, 1]
    assert back.provenance["h_s"].isna().all()  # columns the source lacked are filled


def test_select_and_concat(recorded: ReplaySet) -> None:
    sub = recorded.select([3, 1])
    assert sub.names == [recorded.names[3], recorded.names[1]]
    assert sub.provenance["step"].tolist() == [3, 1]
    both = ReplaySet.concat([sub, recorded.select([0])])
    assert len(both) == 3


def test_duplicate_names_rejected(recorded: ReplaySet) -> None:
    with pytest.raises(InvalidArgument, match="unique"):
        ReplaySet.concat([recorded.select([0]), recorded.select([0])])


@pytest.mark.parametrize("content", [b"not a zip file", None])
def test_load_errors_name_the_argument(tmp_path: Path, content: bytes | None) -> None:
    path = tmp_path / "bad.npz"
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(InvalidArgument, match=r"^--replay="):
        load_replay(path)


def test_load_rejects_other_npz(tmp_path: Path) -> None:
    path = tmp_path / "other.npz"
    np.savez(path, x=np.zeros(3))
    with pytest.raises(InvalidArgument, match="not a replay file"):
        load_replay(path, "replay")


def test_save_needs_npz(recorded: ReplaySet, tmp_path: Path) -> None:
    with pytest.raises(InvalidArgument, match=r"\.npz"):
        save_replay(recorded, tmp_path / "r.csv")
    assert not list(tmp_path.iterdir())


def test_select_steps(acc_case) -> None:
    from ptzcbf_bench.engine.run import make_controller

    ctrl = make_controller(acc_case, "pt_zcbf", "quadprog", record_qps=True)
    acc_case.horizon = 6.0
    traj = run_case(acc_case, "pt_zcbf", "quadprog", controller=ctrl)
    traj.qps = ctrl.qps
    idx = select_steps(traj, 5.0, every=0, window=0.05)
    np.testing.assert_array_equal(idx, np.arange(495, 506))
    idx = select_steps(traj, None, every=100)
    np.testing.assert_array_equal(idx, np.arange(0, 601, 100))


def test_shipped_set() -> None:
    assert SHIPPED.stat().st_size < 1_000_000
    rs = load_replay(SHIPPED)
    assert 300 <= len(rs) <= 2000
    prov = rs.provenance
    assert set(prov["scenario"]) == {"acc_seed_4_2", "acc_seed_4_3"}
    t_minus_T = prov["t"] - 5.0
    assert (t_minus_T.abs() <= 0.1 + 1e-9).sum() >= 50  # steps around t = T
    assert (prov["h_s"].abs() <= 0.5).sum() >= 100  # near the safe-set boundary
    assert str(np.load(SHIPPED)["format"]) == FORMAT
