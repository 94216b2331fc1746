"""tools/table_spread.py: the GT-Maps copied with every keyframe moved by noise (the original untouched),
and the comparison of two tables (largest difference, and the pairs whose verdict flips)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from test_mapping_store import add_session

from slam_movable.mapping.store import MapStore


def test_perturbed_maps_move_every_keyframe_by_the_noise_only(tool, tmp_path: Path) -> None:
    ts = tool("table_spread")
    ref = tmp_path / "T"
    with MapStore(ref / "maps" / "map01_learned.db", create=True) as store:
        add_session(store, "day1", 6)
    before = ref.joinpath("maps", "map01_learned.db").read_bytes()
    done = ts.perturb_maps(ref, tmp_path / "S", 1e-3, seed=0)
    assert done == [{"map": "map01_learned.db", "keyframes": 6, "sigma_m": 1e-3}]
    assert ref.joinpath("maps", "map01_learned.db").read_bytes() == before
    name = "maps/map01_learned.db"
    with MapStore(ref / name) as a, MapStore(tmp_path / "S" / name) as b:
        ka, kb = a.keyframes(), b.keyframes()
        d = np.array([kb[i].pose[:3, 3] - ka[i].pose[:3, 3] for i in range(6)])
        assert np.all(d != 0) and np.abs(d).max() < 1e-2
        for x, y in zip(ka, kb, strict=True):
            np.testing.assert_array_equal(x.pose[:3, :3], y.pose[:3, :3])
            assert a.clouds([x.id])[x.id]["edge"].tobytes() == b.clouds([y.id])[y.id]["edge"].tobytes()
    assert ts.perturb_maps(ref, tmp_path / "S", 1e-3, seed=0) == [{"map": "map01_learned.db", "reused": True}]


def _row(m: str, s: str, filtered: float, full: float) -> dict:
    def r(mae: float) -> dict:
        return {"mae": mae, "mae_after_first_reloc": mae, "mae_z": 0.0, "first_reloc": 0, "n_reloc": 10,
                "accepted_over_1m": 0, "accepted_error_max_m": mae}

    return {"map": m, "sequence": s, "filtered": r(filtered), "full": r(full)}


def test_compare_gives_the_largest_move_and_the_flipped_verdicts(tool) -> None:
    ts = tool("table_spread")
    ref = {"rows": [_row("01", "02", 0.05, 0.06), _row("01", "03", 0.10, 0.30)]}
    new = {"rows": [_row("01", "02", 0.07, 0.06), _row("01", "03", 0.10, 0.30)]}
    res = ts.compare(ref, new, ["filtered", "full"])
    s = res["summary"]["filtered"]
    assert abs(s["d_mae_max"] - 0.02) < 1e-12 and s["worst_pair"] == "01/02" and s["pairs_bit_identical"] == 1
    assert res["summary"]["full"]["d_mae_max"] == 0.0
    assert res["filtered_beats_full_flips"] == ["01/02"]
    assert "flips on 1 pair(s): 01/02" in ts.markdown({**res, "sigma_m": 1e-7, "date_utc": "d", "ref": "T",
                                                       "methods": ["filtered", "full"]}, "cmd")
