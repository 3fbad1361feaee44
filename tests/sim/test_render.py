"""Rendering: masks are exactly where objects change the image, boxes contain their masks, pixels repeat."""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from lab.sim.library import object_type
from lab.sim.robot import RenderedSession, RobotSettings, _World, project, render_session
from lab.sim.scenes import SceneSpec
from matcher import CoveredRegion
from react_sg_client.session import session_differences


def test_render_every_object_seen_with_identity(tiny_spec: SceneSpec, tiny_rendered: RenderedSession) -> None:
    """Every placed object becomes one node with views, its identity and class recorded."""
    session = tiny_rendered.session
    assert not tiny_rendered.unseen
    assert sorted(tiny_rendered.identities.values()) == sorted(p.instance for p in tiny_spec.sessions[0])
    by_instance = {p.instance: p for p in tiny_spec.sessions[0]}
    for obj in session.objects:
        placement = by_instance[tiny_rendered.identities[obj.symbol]]
        assert obj.semantic_label == object_type(placement.type_name).semantic_label
        assert obj.views and all(v.pixel_count >= RobotSettings().min_mask_pixels for v in obj.views)
    assert [o.symbol for o in session.objects] == [f"O({i})" for i in range(len(session.objects))]


def test_render_masks_equal_changed_pixels(tiny_spec: SceneSpec, tiny_rendered: RenderedSession) -> None:
    """Pixels outside all masks equal the empty room's; pixels inside a mask differ from it mostly."""
    session = tiny_rendered.session
    camera = RobotSettings().camera
    with tempfile.TemporaryDirectory() as texture_dir:
        empty = _World(tiny_spec.room, [], Path(texture_dir))
        try:
            for frame in session.frames[::4]:
                background = empty.render(frame.world_T_camera, camera)[0]
                masks = [v.mask for o in session.objects for v in o.views if v.frame_id == frame.id]
                covered = np.logical_or.reduce(masks) if masks else np.zeros(frame.rgb.shape[:2], bool)
                changed = np.any(frame.rgb != background, axis=2)
                # Masks under min_mask_pixels are dropped, so a few changed pixels may lie outside all masks.
                assert np.count_nonzero(changed & ~covered) <= 2 * RobotSettings().min_mask_pixels
                for mask in masks:
                    assert np.count_nonzero(changed & mask) >= 0.8 * np.count_nonzero(mask)
        finally:
            empty.close()


def test_render_boxes_contain_masks(tiny_rendered: RenderedSession) -> None:
    """Each mask lies inside its object's 3-D box projected into the frame (1 px tolerance)."""
    session = tiny_rendered.session
    for obj in session.objects:
        assert obj.bbox is not None
        np.testing.assert_allclose(obj.position, obj.bbox.center)
        corners = np.array(
            [
                [x, y, z]
                for x in obj.bbox.min[:1].tolist() + obj.bbox.max[:1].tolist()
                for y in (obj.bbox.min[1], obj.bbox.max[1])
                for z in (obj.bbox.min[2], obj.bbox.max[2])
            ]
        )
        for view in obj.views:
            frame = session.frame(view.frame_id)
            pixels = project(corners, frame.world_T_camera, frame.intrinsics)
            if np.isnan(pixels).any():
                continue  # a corner behind the camera: the projected box is unbounded
            row0, col0, row1, col1 = view.box()
            assert pixels[:, 0].min() - 1 <= col0 and col1 <= pixels[:, 0].max() + 1, obj.symbol
            assert pixels[:, 1].min() - 1 <= row0 and row1 <= pixels[:, 1].max() + 1, obj.symbol


def test_render_same_spec_identical_pixels(
    tiny_spec: SceneSpec, tiny_settings: RobotSettings, tiny_rendered: RenderedSession
) -> None:
    """Rendering the same session again gives the same frames, masks and graph."""
    again = render_session(tiny_spec, 0, tiny_settings)
    assert session_differences(tiny_rendered.session, again.session) == []
    assert again.identities == tiny_rendered.identities


def test_render_graph_layers_and_region(tiny_spec: SceneSpec, tiny_rendered: RenderedSession) -> None:
    """Places, one room and one building are linked; the covered region holds every object."""
    session = tiny_rendered.session
    assert session.places and len(session.rooms) == 1 and len(session.buildings) == 1
    linked = {e.target for e in session.edges} | {e.source for e in session.edges}
    assert {o.symbol for o in session.objects} <= linked
    assert session.covered_region is not None
    region = CoveredRegion(polygons=(session.covered_region.polygon,))  # the matcher's test of the same polygon
    assert region.contains(np.array([o.position for o in session.objects])).all()
