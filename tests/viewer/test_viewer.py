"""The web viewer in headless Chromium against a real service: map, change markers, history, labelling, auth."""

from __future__ import annotations

import io
import math
from pathlib import Path
from typing import Any

import httpx
import pytest
from PIL import Image

from tests.viewer.conftest import ARTIFACTS, Seeded, ServiceThread, set_move_threshold, settings_for

# The viewer's default "moved >" threshold: matched objects whose straight-line shift is smaller stay put.
MOVE_THRESHOLD_M = 0.3
# The replica scene's matched objects shift by re-observation jitter only (all under 0.3 m): a lower threshold,
# set in the page as a person would, makes some of them count as moved.
LOW_THRESHOLD_M = 0.15


def _shifted(seeded: Seeded, changes: dict[str, Any], threshold: float = MOVE_THRESHOLD_M) -> set[str]:
    """Matched objects of the last session whose straight shift from the session before passes the threshold."""
    listed = seeded.get(f"/maps/{seeded.map_name}/sessions")["data"]
    sessions = sorted((s for s in listed if s["sequence"]), key=lambda s: s["sequence"])
    objects = f"/maps/{seeded.map_name}/objects"
    before = {o["id"]: o for o in seeded.get(objects, limit=100000, as_of_session=sessions[-2]["id"])["data"]}
    now = {o["id"]: o for o in seeded.get(objects, limit=100000)["data"]}
    return {
        m["object_id"]
        for m in changes["matched"]
        if math.dist(now[m["object_id"]]["position"], before[m["object_id"]]["position"]) > threshold
    }


def _open(page: Any, seeded: Seeded, fragment: str = "") -> None:
    page.goto(f"{seeded.url}/#map={seeded.map_name}{fragment}")
    page.wait_for_selector("#status[data-kind=ok]")


def _ids(page: Any, selector: str) -> set[str]:
    return set(page.eval_on_selector_all(selector, "nodes => nodes.map(n => n.dataset.objectId)"))


def _components(pairs: list[tuple[str, str, bool]]) -> set[frozenset[str]]:
    """Connected components of the "same" answers, plus every other labelled object alone (the test's oracle)."""
    parent: dict[str, str] = {}

    def find(x: str) -> str:
        parent.setdefault(x, x)
        while parent[x] != x:
            x = parent[x]
        return x

    for a, b, same in pairs:
        find(a), find(b)
        if same:
            parent[find(a)] = find(b)
    groups: dict[str, set[str]] = {}
    for x in list(parent):
        groups.setdefault(find(x), set()).add(x)
    return {frozenset(g) for g in groups.values()}


def test_viewer_latest_session_draws_every_object_with_its_change_marker(page: Any, seeded: Seeded) -> None:
    """'Now' draws as many objects as the API lists; moved / new / absent markers are the change set's."""
    _open(page, seeded)
    objects = seeded.get(f"/maps/{seeded.map_name}/objects", limit=100000)
    assert page.locator("#map .object").count() == objects["count"]

    changes = seeded.change_sets[1]
    assert not _shifted(seeded, changes) and page.locator("#map .object[data-change=moved]").count() == 0
    set_move_threshold(page, LOW_THRESHOLD_M)
    moved = _shifted(seeded, changes, LOW_THRESHOLD_M)
    new = {n["object_id"] for n in changes["new"]}
    absent = set(changes["absent"])
    assert moved and new and absent  # the replica scene moves, adds and removes objects
    assert _ids(page, "#map .object[data-change=moved]") == moved
    assert _ids(page, "#map .move-arrow") == moved
    assert _ids(page, "#map .object[data-change=new]") == new
    assert _ids(page, "#map .object[data-change=absent]") == absent
    assert _ids(page, "#map .object[data-state=absent]") >= absent  # drawn as ghosts where last seen
    for kind, expected in (("moved", moved), ("new", new), ("absent", absent)):
        assert page.text_content(f"#panel-changes [data-count={kind}] .value") == str(len(expected))
    assert page.locator("#map .room").count() == 1  # the simulated scene's one room, from its places

    page.screenshot(path=str(ARTIFACTS / "viewer.png"))


def test_viewer_first_session_draws_its_objects_all_new(page: Any, seeded: Seeded) -> None:
    """As of session 1, the map shows that session's objects, every one new, with no arrows."""
    sessions = seeded.get(f"/maps/{seeded.map_name}/sessions")["data"]
    first = next(s for s in sessions if s["sequence"] == 1)
    _open(page, seeded)
    page.click("#timeline-track .tick[data-sequence='1'] button")
    page.wait_for_selector("#map-summary:has-text('As of session #1')")
    listed = seeded.get(f"/maps/{seeded.map_name}/objects", limit=100000, as_of_session=first["id"])
    changes = page.eval_on_selector_all("#map .object", "nodes => nodes.map(n => n.dataset.change)")
    assert len(changes) == listed["count"] == len(seeded.change_sets[0]["new"])
    assert set(changes) == {"new"}
    assert page.locator("#map .move-arrow").count() == 0


def test_viewer_click_object_shows_its_history_and_images(page: Any, seeded: Seeded) -> None:
    """Clicking a moved object opens its position history (table and plot), state changes, views and attributes."""
    _open(page, seeded)
    changes = seeded.change_sets[1]
    moved = max(changes["matched"], key=lambda m: m["travel_distance"])["object_id"]
    attributes = f"{seeded.url}/maps/{seeded.map_name}/objects/{moved}/attributes"
    for body in ({"key": "caption", "value": "by the window"}, {"key": "colour", "value": "blue", "shared": True}):
        assert httpx.post(attributes, json=body, timeout=30).status_code == 201
    page.click(f"#map .object[data-object-id='{moved}'] circle.body")
    page.wait_for_selector("#panel-object table.history")
    history = seeded.get(f"/maps/{seeded.map_name}/objects/{moved}/history")
    rows = page.eval_on_selector_all(
        "#panel-object table.history tbody tr", "rows => rows.map(r => r.dataset.sequence)"
    )
    assert rows == [str(h["sequence"]) for h in history["data"]] == ["1", "2"]
    assert page.locator("#panel-object .history-plot .plot-point").count() == 2
    assert page.locator("#map .object.selected").count() == 1
    page.wait_for_function(
        "() => [...document.querySelectorAll('[data-gallery=object-views] img')].some(i => i.naturalWidth > 0)"
    )
    assert page.locator("[data-gallery=cluster-views] img").count() > 0
    # Enlarged: the whole frame the view was cut from, with its mask outlined in the outline colour.
    page.click("[data-gallery=object-views] img >> nth=0")
    outlined = page.wait_for_function(
        """() => {
          const frame = document.querySelector('#image-dialog[open] img.frame');
          const crop = document.querySelector('#image-dialog[open] img.crop');
          if (!frame || !frame.naturalWidth || !crop || !crop.naturalWidth) return null;
          const canvas = document.createElement('canvas');
          [canvas.width, canvas.height] = [frame.naturalWidth, frame.naturalHeight];
          const context = canvas.getContext('2d');
          context.drawImage(frame, 0, 0);
          const pixels = context.getImageData(0, 0, canvas.width, canvas.height).data;
          let outline = 0;
          for (let i = 0; i < pixels.length; i += 4) {
            if (pixels[i] === 255 && pixels[i + 1] === 96 && pixels[i + 2] === 0) outline += 1;
          }
          const size = (image) => [image.naturalWidth, image.naturalHeight];
          return {outline, frame: size(frame), crop: size(crop)};
        }"""
    ).json_value()
    assert outlined["outline"] > 0
    assert outlined["frame"][0] * outlined["frame"][1] > outlined["crop"][0] * outlined["crop"][1]
    page.keyboard.press("Escape")
    assert "first seen" in page.text_content("#panel-object .state-changes")
    badges = page.eval_on_selector_all("#panel-object table.attributes tr", "rows => rows.map(r => r.innerText)")
    assert any("caption" in r and "measured" in r for r in badges)
    assert any("colour" in r and "inherited" in r for r in badges)
    page.screenshot(path=str(ARTIFACTS / "viewer-object.png"))


def test_viewer_wheel_zooms_drag_pans_and_fit_restores(page: Any, seeded: Seeded) -> None:
    """The map zooms about the cursor with the wheel, pans with a drag, and 'fit' brings the whole map back."""
    _open(page, seeded)

    def view() -> list[float]:
        return [float(v) for v in page.get_attribute("#map", "viewBox").split()]

    fitted = view()
    box = page.locator("#map").bounding_box()
    page.mouse.move(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
    page.mouse.wheel(0, -400)
    page.wait_for_function(f"() => document.querySelector('#map').viewBox.baseVal.width < {fitted[2] * 0.9}")
    zoomed = view()
    page.mouse.move(box["x"] + 300, box["y"] + 300)
    page.mouse.down()
    page.mouse.move(box["x"] + 400, box["y"] + 350, steps=5)
    page.mouse.up()
    panned = view()
    assert panned[0] < zoomed[0] and panned[1] < zoomed[1] and panned[2] == pytest.approx(zoomed[2])
    page.click("#zoom-fit")
    assert view() == pytest.approx(fitted)


def test_viewer_labelling_key_presses_store_the_confirmed_groups(page: Any, seeded: Seeded) -> None:
    """S / D answers on proposed pairs are stored, and the API's groups are their connected components."""
    base = f"/maps/{seeded.map_name}/labels"
    assert seeded.get(f"{base}/proposals", limit=3)["count"] >= 2  # the replica's look-alike chairs
    _open(page, seeded)
    page.click(".tabs button[data-tab=labels]")
    answers: list[tuple[str, str, bool]] = []
    for i, key in enumerate("SDS"):
        pair = page.wait_for_selector("#pair[data-pair]:not(.busy)")
        if pair is None:
            break
        a, b = pair.get_attribute("data-object-a"), pair.get_attribute("data-object-b")
        assert a and b
        page.wait_for_function(
            "() => [...document.querySelectorAll('#pair img')].some(i => i.naturalWidth > 0)"
        )  # the masked views are shown before the person answers
        page.keyboard.press(key)
        page.wait_for_selector(f"#label-answered:text-is('{i + 1}')")
        page.wait_for_selector("#pair:not(.busy)")
        answers.append((min(a, b), max(a, b), key == "S"))
        if page.get_attribute("#pair", "data-pair") is None:
            break  # nothing left to ask
    assert len(answers) >= 2
    page.screenshot(path=str(ARTIFACTS / "viewer-labelling.png"))

    stored = {(x["object_a_id"], x["object_b_id"]): x["same"] for x in seeded.get(base)["data"]}
    assert {(a, b): same for a, b, same in answers}.items() <= stored.items()
    everything = [(a, b, same) for (a, b), same in stored.items()]
    groups = seeded.get(f"{base}/groups")
    assert {frozenset(g["object_ids"]) for g in groups["data"]} == _components(everything)
    assert page.locator("#label-groups li").count() == groups["count"]
    # No proposal asks again about a pair the answers already decide.
    group_of = {x: g for g in _components(everything) for x in g}
    different = {frozenset((group_of[a], group_of[b])) for a, b, same in everything if not same}
    for proposal in seeded.get(f"{base}/proposals", limit=20)["data"]:
        a, b = proposal["object_a"]["id"], proposal["object_b"]["id"]
        if a in group_of and b in group_of:
            assert group_of[a] != group_of[b]
            assert frozenset((group_of[a], group_of[b])) not in different


def test_label_api_bad_pairs_are_rejected_with_problems(seeded: Seeded) -> None:
    """A pair of one object, of two classes, or with an unknown object is refused with a specific problem."""
    objects = seeded.get(f"/maps/{seeded.map_name}/objects", limit=100000)["data"]
    one = objects[0]
    other_class = next(o for o in objects if o["semantic_label"] != one["semantic_label"])
    url = f"{seeded.url}/maps/{seeded.map_name}/labels"

    def post(a: str, b: str) -> httpx.Response:
        return httpx.post(url, json={"object_a_id": a, "object_b_id": b, "same": True}, timeout=30)

    twice = post(one["id"], one["id"])
    assert twice.status_code == 422 and "two different objects" in twice.json()["detail"]
    mixed = post(one["id"], other_class["id"])
    assert mixed.status_code == 422 and "different classes" in mixed.json()["detail"]
    unknown = post(one["id"], "00000000-0000-4000-8000-000000000000")
    assert unknown.status_code == 404


def test_label_api_answer_again_replaces_the_answer(seeded: Seeded) -> None:
    """Answering a pair twice keeps one row, with the latest answer and the pair's embedding distance."""
    chairs = [
        o
        for o in seeded.get(f"/maps/{seeded.map_name}/objects", limit=100000)["data"]
        if o["semantic_label"] == "chair"
    ]
    a, b = sorted([chairs[-1]["id"], chairs[-2]["id"]])
    url = f"{seeded.url}/maps/{seeded.map_name}/labels"
    first = httpx.post(url, json={"object_a_id": b, "object_b_id": a, "same": False}, timeout=30)
    again = httpx.post(url, json={"object_a_id": a, "object_b_id": b, "same": True}, timeout=30)
    assert first.status_code == again.status_code == 201, again.text
    assert first.json()["id"] == again.json()["id"] and again.json()["same"] is True
    assert (again.json()["object_a_id"], again.json()["object_b_id"]) == (a, b)  # stored in canonical order
    assert again.json()["visual_distance"] is not None
    assert (
        sum(
            1
            for x in seeded.get(f"/maps/{seeded.map_name}/labels")["data"]
            if {x["object_a_id"], x["object_b_id"]} == {a, b}
        )
        == 1
    )


def test_viewer_evaluation_plot_404_until_uploaded_then_shown(page: Any, seeded: Seeded) -> None:
    """The Model tab says so when no evaluation exists, and shows the F1-against-γ plot once one is uploaded."""
    url = f"{seeded.url}/maps/{seeded.map_name}/evaluation.png"
    assert httpx.get(url, timeout=30).status_code == 404
    assert httpx.put(url, content=b"not a png", timeout=30).status_code == 422
    _open(page, seeded)
    page.click(".tabs button[data-tab=model]")
    page.wait_for_selector("#evaluation:has-text('No evaluation has been run')")
    page.wait_for_selector("#training:has-text('No training job yet')")

    buffer = io.BytesIO()
    Image.new("RGB", (64, 48), (40, 90, 200)).save(buffer, format="PNG")
    assert (
        httpx.put(url, content=buffer.getvalue(), headers={"content-type": "image/png"}, timeout=30).status_code == 204
    )
    assert httpx.get(url, timeout=30).content == buffer.getvalue()
    page.reload()
    page.click(".tabs button[data-tab=model]")
    page.wait_for_function("() => document.querySelector('#evaluation img')?.naturalWidth === 64")


def test_viewer_token_entry_authorises_calls_and_stays_in_session_storage(
    page: Any, seeded: Seeded, tmp_path_factory: pytest.TempPathFactory
) -> None:
    """With auth on, the page asks for a key; the typed token is sent as Bearer and kept only in sessionStorage."""
    state_dir: Path = tmp_path_factory.mktemp("viewer-auth")
    with ServiceThread(settings_for(seeded.database_url, state_dir, auth=True)) as service:
        token = (state_dir / "admin.token").read_text().strip()
        page.goto(f"{service.url}/")
        page.wait_for_selector("#status[data-kind=auth]")
        page.fill("#token-input", token)
        page.press("#token-input", "Enter")
        page.wait_for_selector("#status[data-kind=ok]")
        assert page.input_value("#map-select") == seeded.map_name
        assert page.locator("#map .object").count() > 0
        assert page.evaluate("sessionStorage.getItem('react-sg.token')") == token
        assert page.evaluate("localStorage.length") == 0
        assert page.input_value("#token-input") == ""  # not left on screen either
