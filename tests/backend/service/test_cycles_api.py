"""Repetitions over the API: segmentation of an uploaded lunge, exclusion persisted, left vs right."""

from __future__ import annotations

import numpy as np
import pytest

from tests.backend.service.harness import Api


def _session_bytes(task: str, side: str, seed: int, tmp_path, **kw):
    from backend.formats.open_csv import write_session_csv
    from estimator.simulate import simulate

    sim = simulate(task, side=side, seed=seed, noise="mtw", **kw)
    path = tmp_path / f"{task}-{side}-{seed}.csv"
    write_session_csv(path, sim.recording)
    return sim, path.read_bytes()


def test_lunge_repetitions_exclusion_and_comparison(alice: Api, bob: Api, tmp_path):
    pid = alice.create_patient("Two Legs")
    sim_r, right = _session_bytes("lunge", "right", 21, tmp_path, repetitions=5)
    sim_l, left = _session_bytes("lunge", "left", 22, tmp_path, repetitions=5)
    sid_r = alice.upload(pid, [("right.csv", right)], side="right", task="lunge").json()["id"]
    sid_l = alice.upload(pid, [("left.csv", left)], side="left", task="lunge").json()["id"]
    assert alice.wait_analysed(sid_r)["status"] == "done"
    assert alice.wait_analysed(sid_l)["status"] == "done"

    view = alice.get(f"/api/sessions/{sid_r}/cycles").json()
    assert view["kind"] == "repetition" and len(view["rows"]) == 5
    truth = [sim_r.truth.flexion_deg[(sim_r.truth.time_s >= a) & (sim_r.truth.time_s <= b)].max()
             for a, b in sim_r.truth.repetitions_s]
    peaks = [r["peak_flexion_deg"] for r in view["rows"]]
    np.testing.assert_allclose(peaks, truth, atol=2.0)
    assert view["mean"]["peak_flexion_deg"] == pytest.approx(np.mean(peaks), abs=1e-3)
    assert len(view["curves"]["percent"]) == 101 and len(view["curves"]["cycles"]["flexion"]) == 5
    assert view["normative"] is None                                        # only for gait

    # exclude the deepest repetition: the mean drops, and it stays excluded for the next reader
    deepest = int(np.argmax(peaks)) + 1
    changed = alice.http.put(f"/api/sessions/{sid_r}/cycles/{deepest}", json={"excluded": True},
                             headers={"X-CSRF-Token": alice.http.cookies["csrftoken"]})
    assert changed.status_code == 200, changed.text
    after = changed.json()
    assert after["excluded"] == [deepest] and deepest not in after["included"]
    assert after["mean"]["peak_flexion_deg"] < view["mean"]["peak_flexion_deg"] - 0.1
    assert alice.get(f"/api/sessions/{sid_r}/cycles").json()["excluded"] == [deepest]
    assert alice.http.put(f"/api/sessions/{sid_r}/cycles/99", json={"excluded": True},
                          headers={"X-CSRF-Token": alice.http.cookies["csrftoken"]}).status_code == 404
    assert alice.http.put(f"/api/sessions/{sid_r}/cycles/1", json={"excluded": True}).status_code == 403
    assert bob.get(f"/api/sessions/{sid_r}/cycles").status_code == 404

    cmp = alice.get(f"/api/patients/{pid}/comparison", params={"task": "lunge"}).json()
    assert cmp["right"]["session_id"] == sid_r and cmp["left"]["session_id"] == sid_l
    right, left = cmp["right"]["mean"]["peak_flexion_deg"], cmp["left"]["mean"]["peak_flexion_deg"]
    assert cmp["symmetry_index_pct"]["peak_flexion_deg"] == pytest.approx(
        100 * (right - left) / (0.5 * (right + left)), abs=0.01)
    assert cmp["difference_right_minus_left"]["peak_flexion_deg"] == pytest.approx(right - left, abs=1e-3)
    assert "varus_at_peak_flexion_deg" not in cmp["symmetry_index_pct"]        # signed: difference only
    assert bob.get(f"/api/patients/{pid}/comparison", params={"task": "lunge"}).status_code == 404


def test_gait_strides_with_normative_band(alice: Api, tmp_path):
    """The bundled normative band is Schwartz 2008 (4–17 years): given for a child, for an adult or an unknown
    age none, with the reason (issue 14.3)."""
    pid = alice.create_patient("Walker", date_of_birth="2014-05-01")
    sim, walk = _session_bytes("gait", "right", 5, tmp_path)
    sid = alice.upload(pid, [("walk.csv", walk)], side="right", task="gait",
                       recorded_at="2025-03-14T10:00:00+00:00").json()["id"]
    assert alice.wait_analysed(sid)["status"] == "done"
    view = alice.get(f"/api/sessions/{sid}/cycles").json()
    assert view["kind"] == "stride"
    assert len(view["rows"]) == len(sim.truth.heel_strikes_s) - 1
    assert view["normative"]["citation"].startswith("Schwartz") and len(view["normative"]["mean_deg"]) == 101
    assert view["normative_note"] == ""
    mean_curve = np.array(view["curves"]["mean"]["flexion"])
    assert 40 < mean_curve.max() < 80 and 55 < int(np.argmax(mean_curve)) < 85    # swing peak
    for name, born, needle in (("Adult Walker", "1961-07-02", "was 63 at the recording"),
                               ("Unknown Age", None, "age is not known")):
        other = alice.create_patient(name, **({"date_of_birth": born} if born else {}))
        sid = alice.upload(other, [("walk.csv", walk)], side="right", task="gait",
                           recorded_at="2025-03-14T10:00:00+00:00").json()["id"]
        assert alice.wait_analysed(sid)["status"] == "done"
        view = alice.get(f"/api/sessions/{sid}/cycles").json()
        assert view["normative"] is None and needle in view["normative_note"], (name, view["normative_note"])


def test_outlier_strides_are_left_out_by_default_and_can_be_included_again(alice: Api):
    """Issue 14.5 on the real DOT walk of tests/data: its unsettled first stride is marked with the reason and
    left out of the mean; the clinician includes it again, and a re-analysis keeps that choice."""
    from pathlib import Path

    data = Path(__file__).resolve().parents[2] / "data" / "xsens" / "imt-knee-tracking2"
    pid = alice.create_patient("Real Walker")
    files = [(name, (data / name).read_bytes()) for name in ("tibia.csv", "femur.csv")]
    sid = alice.upload(pid, files, side="right", task="gait").json()["id"]
    assert alice.wait_analysed(sid)["status"] == "done"
    view = alice.get(f"/api/sessions/{sid}/cycles").json()
    first = view["rows"][0]
    assert first["outlier"] and "uncertainty" in first["outlier"], first
    outliers = [r["number"] for r in view["rows"] if r["outlier"]]
    assert view["excluded"] == outliers and first["number"] not in view["included"]
    clean = [r["peak_flexion_deg"] for r in view["rows"] if not r["outlier"]]
    assert view["mean"]["peak_flexion_deg"] == pytest.approx(np.mean(clean), abs=1e-3)

    csrf = {"X-CSRF-Token": alice.http.cookies["csrftoken"]}
    r = alice.http.put(f"/api/sessions/{sid}/cycles/{first['number']}", json={"excluded": False}, headers=csrf)
    assert r.status_code == 200 and first["number"] in r.json()["included"]
    assert alice.post(f"/api/sessions/{sid}/reanalyze").status_code == 202
    assert alice.wait_analysed(sid)["status"] == "done"
    again = alice.get(f"/api/sessions/{sid}/cycles").json()
    assert again["analysis_id"] != view["analysis_id"]
    assert first["number"] in again["included"] and again["rows"][0]["outlier"]
    assert set(again["excluded"]) == set(outliers) - {first["number"]}
