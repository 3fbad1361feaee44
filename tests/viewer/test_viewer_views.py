"""The viewer's timeline, compare view, 3D view, small-screen layout, refused keys and live updates, in Chromium."""

from __future__ import annotations

import math
import threading
import uuid
from dataclasses import replace
from pathlib import Path
from typing import Any

import httpx
import pytest

from graph_store import database, keys
from graph_store.models import Role
from lab.sim.robot import CameraSettings, RobotSettings, render_session
from lab.sim.scenes import scene_from_name
from react_sg_client.publisher import PublishResult, publish_sessions
from react_sg_client.wire import zenoh_config
from tests.viewer.conftest import (
    ARTIFACTS,
    SMALL_SCREEN,
    Seeded,
    ServiceThread,
    free_port,
    set_move_threshold,
    settings_for,
)

#: Seven objects in one room: the smallest scene a robot streams in a few seconds.
TINY_SCENE = "generated:objects=7,size=6x5,seed=5"


def _open(page: Any, seeded: Seeded, fragment: str = "") -> None:
    page.goto(f"{seeded.url}/#map={seeded.map_name}{fragment}")
    page.wait_for_selector("#status[data-kind=ok]")


def _applied(seeded: Seeded) -> list[dict[str, Any]]:
    sessions = seeded.get(f"/maps/{seeded.map_name}/sessions")["data"]
    return sorted((s for s in sessions if s["sequence"] is not None), key=lambda s: s["sequence"])


def test_viewer_timeline_each_session_shows_its_change_set(page: Any, seeded: Seeded) -> None:
    """One timeline entry per applied session, each with its change set's matched / new / absent counts."""
    _open(page, seeded)
    sessions = _applied(seeded)
    ticks = page.eval_on_selector_all(
        "#timeline-track .tick[data-sequence]",
        "ticks => ticks.map(t => ({...t.dataset, text: t.innerText}))",
    )
    assert [t["sessionId"] for t in ticks] == [s["id"] for s in sessions]
    for tick, session in zip(ticks, sessions, strict=True):
        changes = seeded.get(f"/maps/{seeded.map_name}/sessions/{session['id']}/changes")
        expected = {"matched": len(changes["matched"]), "new": len(changes["new"]), "absent": len(changes["absent"])}
        assert {k: int(tick[k]) for k in expected} == expected
        assert f"+{expected['new']}" in tick["text"] and f"−{expected['absent']}" in tick["text"]
    assert page.locator("#timeline-track .tick.now").count() == 1


def test_viewer_timeline_past_session_legend_counts_what_existed_then(page: Any, seeded: Seeded) -> None:
    """As of session 1, the cluster legend counts only the objects present after session 1."""
    first = _applied(seeded)[0]
    _open(page, seeded)
    page.click(f"#timeline-track .tick[data-session-id='{first['id']}'] button")
    page.wait_for_selector("#map-summary:has-text('As of session #1')")
    then = seeded.get(f"/maps/{seeded.map_name}/objects", limit=100000, as_of_session=first["id"])["data"]
    present: dict[str, int] = {}
    for o in then:
        if o["state"] == "present":
            present[o["cluster_id"]] = present.get(o["cluster_id"], 0) + 1
    rows = page.eval_on_selector_all("#cluster-legend li[data-cluster-id]", "rows => rows.map(r => r.dataset)")
    shown = {r["clusterId"]: int(r["count"]) for r in rows}
    assert shown and shown.items() <= present.items()  # the legend lists at most 8; each count is of then
    more = page.locator("#cluster-legend li.muted")
    assert len(shown) + (int(more.inner_text().split()[0].lstrip("+")) if more.count() else 0) == len(present)


def test_viewer_compare_two_sessions_counts_moves_by_shift(page: Any, seeded: Seeded) -> None:
    """Comparing session 1 with 2 shows what appeared, went and shifted past the threshold in between."""
    first, second = _applied(seeded)[:2]
    _open(page, seeded)
    page.click("#compare-toggle")
    page.click(f"#timeline-track .tick[data-session-id='{second['id']}'] button")  # either order
    page.click(f"#timeline-track .tick[data-session-id='{first['id']}'] button")
    page.wait_for_selector("#map-summary:has-text('Session #1 → #2')")
    objects = f"/maps/{seeded.map_name}/objects"
    before = {o["id"]: o for o in seeded.get(objects, limit=100000, as_of_session=first["id"])["data"]}
    after = {o["id"]: o for o in seeded.get(objects, limit=100000, as_of_session=second["id"])["data"]}
    new = {i for i, o in after.items() if i not in before and o["state"] == "present"}
    gone = {i for i, o in after.items() if i in before and before[i]["state"] == "present" and o["state"] == "absent"}
    threshold = float(page.input_value("#move-threshold"))
    moved = {
        i
        for i, o in after.items()
        if i in before
        and o["state"] == before[i]["state"] == "present"
        and math.dist(o["position"], before[i]["position"]) > threshold
    }
    assert new and gone
    for kind, expected in (("new", new), ("absent", gone), ("moved", moved)):
        drawn = page.eval_on_selector_all(f"#map .object[data-change={kind}]", "ns => ns.map(n => n.dataset.objectId)")
        assert set(drawn) == expected, kind
        assert page.text_content(f"#panel-changes [data-count={kind}] .value") == str(len(expected))
    # A lower threshold counts more moves, at once.
    page.fill("#move-threshold", "0")
    page.dispatch_event("#move-threshold", "change")
    page.wait_for_function(
        "n => document.querySelectorAll('#map .object[data-change=moved]').length >= n", arg=len(moved)
    )
    assert "from=" in page.evaluate("location.hash")


def test_viewer_3d_view_draws_a_box_per_object(page: Any, seeded: Seeded) -> None:
    """The 3D tab draws as many boxes as the API lists objects, ghosts and arrows included, on a WebGL canvas."""
    _open(page, seeded)
    set_move_threshold(page, 0.15)  # the replica's matched objects shift less than the default 0.3 m
    page.click("#view-3d")
    page.wait_for_selector("#scene3d[data-state=drawn]")
    objects = seeded.get(f"/maps/{seeded.map_name}/objects", limit=100000)["data"]
    data = page.eval_on_selector("#scene3d", "n => ({...n.dataset})")
    assert int(data["boxes"]) == len(objects)
    assert int(data["ghosts"]) == sum(1 for o in objects if o["state"] != "present")
    assert int(data["arrows"]) == page.locator("#map .object[data-change=moved]").count() > 0
    latest = _applied(seeded)[-1]["id"]
    path = seeded.get(f"/maps/{seeded.map_name}/sessions/{latest}/trajectory")
    assert int(data["trajectory"]) == path["count"] > 1  # the camera's path of the latest session
    # It really drew: the canvas holds more than the background and the grid.
    colours = page.evaluate(
        """() => {
          const c = document.querySelector('#scene3d canvas');
          const copy = Object.assign(document.createElement('canvas'), {width: c.width, height: c.height});
          copy.getContext('2d').drawImage(c, 0, 0);
          const px = copy.getContext('2d').getImageData(0, 0, c.width, c.height).data;
          const seen = new Set();
          for (let i = 0; i < px.length; i += 16) {
            seen.add((px[i] >> 4) * 256 + (px[i + 1] >> 4) * 16 + (px[i + 2] >> 4));
          }
          return seen.size;
        }"""
    )
    assert colours > 8
    page.screenshot(path=str(ARTIFACTS / "viewer-3d.png"))


@pytest.mark.parametrize("viewport", [SMALL_SCREEN])
def test_viewer_small_screen_layout_keeps_one_header_line_and_a_large_map(page: Any, seeded: Seeded) -> None:
    """At 1280×720 the header stays one line, the map keeps most of the screen, and labels keep 12 px."""
    _open(page, seeded)
    header = page.locator("header").bounding_box()
    assert header["height"] < 50  # one line of controls
    tops = page.eval_on_selector_all("header > *", "ns => ns.map(n => Math.round(n.getBoundingClientRect().top))")
    assert max(tops) - min(tops) < 12
    box = page.locator("#map").bounding_box()
    assert box["width"] >= 800 and box["height"] >= 520
    assert page.locator("#side").bounding_box()["x"] + 300 <= SMALL_SCREEN["width"]
    sizes = set(
        page.eval_on_selector_all(
            "#map .object-label[data-placed='1']",
            "ns => ns.map(n => Math.round(n.getBoundingClientRect().height))",
        )
    )
    page.click("#zoom-in")
    page.click("#zoom-in")
    zoomed = set(
        page.eval_on_selector_all(
            "#map .object-label[data-placed='1']",
            "ns => ns.map(n => Math.round(n.getBoundingClientRect().height))",
        )
    )
    assert sizes and zoomed and max(sizes | zoomed) - min(sizes | zoomed) <= 16  # one or two lines, at any zoom
    page.click("#zoom-fit")
    page.screenshot(path=str(ARTIFACTS / "viewer-1280x720.png"))
    labels = page.eval_on_selector_all(
        "#map .object-label[data-placed='1']",
        "ns => ns.map(n => { const r = n.getBoundingClientRect(); return [r.left, r.top, r.right, r.bottom]; })",
    )
    overlaps = sum(
        1
        for i, a in enumerate(labels)
        for b in labels[i + 1 :]
        if a[0] < b[2] - 1 and b[0] < a[2] - 1 and a[1] < b[3] - 1 and b[1] < a[3] - 1
    )
    assert overlaps == 0


def test_viewer_bad_token_says_so_and_clears_the_map(
    page: Any, seeded: Seeded, tmp_path_factory: pytest.TempPathFactory
) -> None:
    """After a good key drew the map, a refused key says it was refused and leaves no object on screen."""
    state_dir: Path = tmp_path_factory.mktemp("viewer-bad-token")
    engine = database.make_engine(seeded.database_url, pool_size=1)
    try:
        with database.make_sessionmaker(engine).begin() as db:
            _, token = keys.add_api_key(db, name="viewer-reader", role=Role.READER)
    finally:
        engine.dispose()
    with ServiceThread(settings_for(seeded.database_url, state_dir, auth=True)) as service:
        events = f"{service.url}/maps/{seeded.map_name}/events"
        assert httpx.get(events, timeout=30).status_code == 401  # the live feed is a read like any other
        page.goto(f"{service.url}/#map={seeded.map_name}")
        page.fill("#token-input", token)
        page.press("#token-input", "Enter")
        page.wait_for_selector("#status[data-kind=ok]")
        assert page.locator("#map .object").count() > 0
        page.wait_for_selector("#live[data-state=live]")
        page.fill("#token-input", "not-a-key")
        page.press("#token-input", "Enter")
        page.wait_for_selector("#status[data-kind=auth]")
        assert "refused" in page.text_content("#status")
        assert page.locator("#map .object").count() == 0
        assert page.locator("#timeline-track .tick").count() == 0
        assert page.locator("#cluster-legend li").count() == 0


def test_viewer_open_page_updates_while_a_robot_streams(
    page: Any, seeded: Seeded, tmp_path_factory: pytest.TempPathFactory
) -> None:
    """A page left open on a map shows the provisional change sets of a streaming robot, then its applied session."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    map_name = f"live-{uuid.uuid4().hex[:8]}"
    spec = scene_from_name(TINY_SCENE, sessions=1)
    robot = RobotSettings(stop_spacing=1.5, camera=CameraSettings(width=160, height=120), max_views_per_object=4)
    data = replace(render_session(spec, 0, robot).session, map_name=map_name)
    state_dir: Path = tmp_path_factory.mktemp("viewer-live")
    with ServiceThread(settings_for(seeded.database_url, state_dir, auth=False, zenoh_listen=endpoint)) as service:
        assert httpx.post(f"{service.url}/maps", json={"name": map_name}, timeout=30).status_code == 201
        page.goto(f"{service.url}/#map={map_name}")
        page.wait_for_selector("#live[data-state=live]")
        page.wait_for_selector("#map-summary:has-text('No applied sessions yet')")
        page.evaluate(
            """() => { window.sawProvisional = 0; new MutationObserver(() => {
                 if (document.querySelector('.live-banner')) window.sawProvisional += 1;
               }).observe(document.body, {subtree: true, childList: true}); }"""
        )
        results: list[PublishResult] = []
        failures: list[BaseException] = []

        def stream() -> None:
            try:
                results.extend(publish_sessions(zenoh_config(connect=[endpoint]), [data], snapshot_every=2))
            except BaseException as exc:  # reported by the test below
                failures.append(exc)

        publisher = threading.Thread(target=stream, name="simulated-robot")
        publisher.start()
        try:
            page.wait_for_selector("#timeline-track .tick[data-sequence='1']", timeout=180_000)
        finally:
            publisher.join(timeout=180)
        assert not failures, failures
        assert results and results[0].final is not None
        objects = httpx.get(f"{service.url}/maps/{map_name}/objects", params={"limit": 100000}, timeout=30).json()
        page.wait_for_function("n => document.querySelectorAll('#map .object').length === n", arg=objects["count"])
        assert page.evaluate("window.sawProvisional") > 0  # the provisional change sets showed while it streamed
        assert page.locator(".live-banner").count() == 0  # and went once the session was applied
        assert int(page.get_attribute("#live", "data-updates") or 0) >= 1


def test_viewer_3d_without_three_says_how_to_install_it(page: Any, seeded: Seeded) -> None:
    """With three.js not served (not installed), the map still works and the 3D tab says to run npm ci."""
    page.route("**/vendor/three/**", lambda route: route.fulfill(status=404, body="not found"))
    _open(page, seeded)
    assert page.locator("#map .object").count() > 0
    page.click("#view-3d")
    page.wait_for_selector("#scene3d[data-state=missing]")
    assert "npm ci" in page.inner_text("#scene3d")
