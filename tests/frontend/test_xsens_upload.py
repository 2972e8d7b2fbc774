"""Uploading an Xsens MT Manager text-export pair through the dashboard: the page reads each file's device
id, the clinician says which sensor was on the thigh, and the session opens with the ids and the
estimator's warnings in plain words (each code's title and meaning from GET /api/warnings)."""

from __future__ import annotations

from pathlib import Path
from urllib.parse import urlsplit

from tests.frontend.helpers import login, wait_page

DATA = Path(__file__).resolve().parents[1] / "data" / "xsens" / "opensim-core"
SHANK_TXT = DATA / "MT_012005D6_031-000_00B421AF.txt"
THIGH_TXT = DATA / "MT_012005D6_031-000_00B4227B.txt"


def test_xsens_pair_upload_with_thigh_and_shank_chosen(service, watched_page):
    page, watch = watched_page
    paths: list[str] = []
    page.on("request", lambda req: paths.append(urlsplit(req.url).path))
    pid = service.api("a").create_patient("Xsens Patient")
    login(page, service.base_url, *service.users["a"][:2])
    page.goto(f"{service.base_url}/#/patients/{pid}/upload")
    wait_page(page, "upload")
    page.set_input_files("#upload-files", [str(SHANK_TXT), str(THIGH_TXT)])      # shank first, on purpose
    page.wait_for_selector("#thigh-file")
    options = page.eval_on_selector_all("#thigh-file option", "os => os.map(o => o.textContent)")
    assert options[1].startswith("00B421AF") and options[2].startswith("00B4227B"), options
    # the MT Manager ids say nothing about the segments: nothing is pre-selected, the clinician must choose,
    # and sees what each file holds
    assert page.eval_on_selector("#thigh-file", "s => s.value") == ""
    assert page.is_disabled("#upload-submit")
    assert "do not say which sensor was on the thigh" in page.inner_text("#pairing-note")
    rows = page.eval_on_selector_all("#sensor-files tbody tr", "rs => rs.map(r => r.innerText.split('\\t'))")
    assert [r[1] for r in rows] == ["00B421AF", "00B4227B"] and all(r[2] == "33.7 s" and r[3] == "100 Hz"
                                                                    for r in rows), rows
    page.select_option("#thigh-file", "1")                                         # the 00B4227B file
    assert page.eval_on_selector("#shank-file", "s => s.value") == "0"             # the other one follows
    assert not page.is_disabled("#upload-submit")
    page.select_option("#upload-side", "left")
    page.select_option("#upload-task", "other")
    page.click("#upload-submit")
    page.wait_for_function("() => location.hash.startsWith('#/sessions/')", timeout=180_000)
    wait_page(page, "session", timeout=120_000)
    meta = page.inner_text("#session-meta")
    assert "thigh 00B4227B" in meta and "shank 00B421AF" in meta, meta
    sid = int(page.evaluate("location.hash").rsplit("/", 1)[1])
    api_session = service.api("a").get(f"/api/sessions/{sid}").json()
    assert api_session["format"] == "xsens-txt" and api_session["status"] == "done"
    # every warning appears, headed by its code's title and meaning from the table the API serves, with the
    # full text below it, in the API's order
    table = {k["code"]: k for k in service.api("a").get("/api/warnings").json()}
    assert api_session["warnings"], "OpenSim's test pair is not a knee's motion: the estimator should warn"
    items = page.eval_on_selector_all(
        "#session-warnings li[data-code]",
        "lis => lis.map(li => ({code: li.dataset.code, title: li.querySelector('strong').textContent, "
        "detail: li.querySelector('div').textContent, text: li.textContent}))")
    assert [i["code"] for i in items] == [w["code"] for w in api_session["warnings"]], items
    for item, w in zip(items, api_session["warnings"], strict=True):
        kind = table[w["code"]]
        # the full text, started as a sentence (issue 14.12: "the two sensors …" → "The two sensors …")
        assert item["title"] == kind["title"] and item["detail"] == w["text"][:1].upper() + w["text"][1:], (item, w)
        assert kind["meaning"] in item["text"], (item, kind)
    # a code the page's table does not know takes the general remark's title and meaning, as in the PDF
    unknown = page.evaluate("""async () => {
        const words = await import('/js/words.js');
        const kinds = await words.loadWarningKinds();
        return [words.clinicianWarning({code: 'from_a_newer_server', text: 'some text'}, kinds),
                words.clinicianWarning({code: 'input_from_a_newer_reader', text: 'read it'}, kinds)];
    }""")
    assert unknown == [{"title": table["note"]["title"], "meaning": table["note"]["meaning"], "detail": "Some text"},
                       {"title": table["input_note"]["title"], "meaning": table["input_note"]["meaning"],
                        "detail": "Read it"}], unknown
    assert paths.count("/api/warnings") == 1, paths             # fetched once per page load
    assert not watch.page_errors and not watch.console_errors, (watch.page_errors, watch.console_errors)


def test_xsens_pair_with_the_same_sensor_twice_is_refused(service, watched_page):
    page, watch = watched_page
    pid = service.api("a").create_patient("Xsens Twice")
    login(page, service.base_url, *service.users["a"][:2])
    page.goto(f"{service.base_url}/#/patients/{pid}/upload")
    wait_page(page, "upload")
    page.set_input_files("#upload-files", [str(THIGH_TXT), str(THIGH_TXT.with_name("MT46_01-000_00B42D4D.txt"))])
    page.wait_for_selector("#thigh-file")
    page.select_option("#thigh-file", "0")
    page.click("#upload-submit")
    page.wait_for_selector("#upload-error:not([hidden])", timeout=60_000)
    msg = page.inner_text("#upload-error")
    assert msg.startswith("The recording was not accepted:") and len(msg) > 40, msg
    assert "Traceback" not in msg
    assert service.api("a").get(f"/api/patients/{pid}").json()["sessions"] == []


def _tagged_dot(tmp_path: Path, source: Path, tag: str) -> Path:
    """The DOT test file with its DeviceTag set to a segment name, as a clinic names its sensors."""
    text = source.read_text(encoding="utf-8")
    lines = [f"DeviceTag:,{tag}" if ln.startswith("DeviceTag:") else ln for ln in text.splitlines()]
    assert lines != text.splitlines(), "the DOT file has no DeviceTag line"
    out = tmp_path / f"{tag}.csv"
    out.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return out


def test_dot_pair_picked_tibia_first_is_paired_by_its_device_tags(service, watched_page, tmp_path):
    """Issue 14 (1): the page pairs by the command line's rule, not by the order the files were picked."""
    dot = Path(__file__).resolve().parents[1] / "data" / "xsens" / "xsens-dot"
    femur = _tagged_dot(tmp_path, dot / "LFemur_20210820_202113_831.csv", "LFemur")
    tibia = _tagged_dot(tmp_path, dot / "LTibia_20210820_202113_811.csv", "LTibia")
    page, watch = watched_page
    pid = service.api("a").create_patient("Dot Patient")
    login(page, service.base_url, *service.users["a"][:2])
    page.goto(f"{service.base_url}/#/patients/{pid}/upload")
    wait_page(page, "upload")
    page.set_input_files("#upload-files", [str(tibia), str(femur)])                 # tibia first
    page.wait_for_selector("#thigh-file")
    chosen = page.eval_on_selector("#thigh-file", "s => s.options[s.selectedIndex].textContent")
    assert chosen.startswith("LFEMUR") or chosen.startswith("LFemur"), chosen
    chosen = page.eval_on_selector("#shank-file", "s => s.options[s.selectedIndex].textContent")
    assert chosen.lower().startswith("ltibia"), chosen
    assert "device tags" in page.inner_text("#pairing-note")
    assert not page.is_disabled("#upload-submit")
    # the CLI pairs the same files the same way, in either order
    from backend.formats.detect import describe_sensor_files
    for order in ([tibia, femur], [femur, tibia]):
        p = describe_sensor_files(order)
        assert p.sensors[p.thigh].file == femur.name and p.sensors[p.shank].file == tibia.name
    assert not watch.page_errors and not watch.console_errors, (watch.page_errors, watch.console_errors)
