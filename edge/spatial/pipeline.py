"""The edge's dual-layer perception, frame by frame.

    pipe = SpatialPipeline(SpatialConfig(), "attributes", "Dock the plug into the receptacle.")   # masks: config.mask
    graph = pipe.update(camera.read_latest(50.0), robot.state())   # -> SceneGraph

I/O contract: reads one :class:`~progvlm.edge.interfaces.RGBDFrame` and the
:class:`~progvlm.edge.interfaces.RobotState` sampled with it; returns a
:class:`~progvlm.common.messages.SceneGraph` (base frame, as the wire carries it) that the edge
process publishes on ``progvlm/<robot>/scene``. Nothing here reads ground truth: only pixels,
depth, K, T_ee_cam and the robot state. The camera's own mask is read only with the ``oracle``
segmenter (an ablation); with any other, ``frame.mask`` is hidden from every stage.

Stages, each a method of :meth:`SpatialPipeline.update` over the module that owns its policy
(``timings`` holds the last frame's CPU seconds per stage, ``time.process_time``, so other load
on the machine does not inflate them):

========== ================================================================================
check      :mod:`.frames`: the frame is usable, else a typed ``BadFrameError``
segments   :mod:`.masks` (the segmenter, ``SpatialConfig.mask``), then :mod:`.segments`: its instances
support    :mod:`.support`: the table plane, refit when due, the robot's hand left out
register   :mod:`.registration`: task pixels at each zone's stride -> space elements, features
label      :mod:`.labeling`: instruction phrases for the segments
envelopes  :mod:`.network` (association, in-hand and partial views), :mod:`.partition`
           (zone hysteresis), :mod:`.envelopes` and :mod:`.view_union` (the fits)
components :mod:`.components`: the near-zone survey
network    :mod:`.network`: tracks unseen in view decay
graph      :mod:`.scene_graph`: the graph as it goes on the wire
========== ================================================================================
"""

from __future__ import annotations

import time
from collections import Counter
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt
from progvlm.common.errors import BadFrameError, EmptyMaskError
from progvlm.common.messages import SceneGraph
from progvlm.edge.interfaces import RGBDFrame, RobotState
from progvlm.edge.spatial import components as comp
from progvlm.edge.spatial.config import SpatialConfig
from progvlm.edge.spatial.envelopes import Envelope, SupportPlane, fit
from progvlm.edge.spatial.frames import check_frame
from progvlm.edge.spatial.labeling import LABELERS, Label, Labeler, SegmentFeatures, describe_segments
from progvlm.edge.spatial.masks import SEGMENTERS, Segmenter
from progvlm.edge.spatial.network import Candidate, SpatialNetwork, ViewUse, label_vote
from progvlm.edge.spatial.partition import Zone, edges, zone_of, zone_with_hysteresis
from progvlm.edge.spatial.projection import DepthArray, RayCache, backproject, compose_T_base_cam
from progvlm.edge.spatial.registration import (
    Registration,
    element_spreads,
    pixel_stride,
    register_segments,
    select_pixels,
)
from progvlm.edge.spatial.scene_graph import build_scene_graph, empty_scene_graph
from progvlm.edge.spatial.segments import Segment, Segmentation, find_segments, unclaimed_pixels
from progvlm.edge.spatial.support import SupportTracker
from progvlm.edge.spatial.view_union import Fused, ViewUnion
from progvlm.edge.spatial.visibility import in_view, occluded, truncated

FloatArray = npt.NDArray[np.float64]
STAGES = ("check", "segments", "support", "register", "label", "envelopes", "components", "network", "graph")


@dataclass(frozen=True)
class _View:
    """One usable frame, prepared: poses, the zones' focus, the mask and its segments."""

    frame: RGBDFrame
    T_base_ee: FloatArray
    T_base_cam: FloatArray
    focus: FloatArray
    mask: npt.NDArray[np.int32]
    depth: DepthArray
    depth_flat: DepthArray
    rays: FloatArray
    segmentation: Segmentation


@dataclass
class _Detection:
    segment: Segment
    zone: Zone
    centroid_point: FloatArray
    reg: Registration
    features: SegmentFeatures
    truncated: bool
    """The segment touches the image border: only part of the object is in view."""
    occluded: bool = False
    """Something nearer cuts the segment's outline (a held bar over a slot)."""


@dataclass(frozen=True)
class _Fitted:
    """A detection that refit its track's envelope, for the component survey."""

    track_id: int
    detection: _Detection
    gathered: FloatArray | None
    """The points of the track's union of near-zone views (None: no union)."""
    fused: Fused | None


class SpatialPipeline:
    """Segments → labels → registered elements → envelopes → tracked network → scene graph."""

    def __init__(self, config: SpatialConfig | None = None, labeler: Labeler | str = "attributes", instruction: str = "",
                 segmenter: Segmenter | str | None = None) -> None:
        self.config = config or SpatialConfig()
        self.labeler: Labeler = LABELERS.resolve(labeler)() if isinstance(labeler, str) else labeler
        segmenter = self.config.mask if segmenter is None else segmenter
        self.segmenter: Segmenter = (SEGMENTERS.resolve(segmenter)(self.config.masks) if isinstance(segmenter, str)
                                     else segmenter)
        self.instruction = instruction
        self.network = SpatialNetwork(self.config.network)
        self.rays = RayCache()
        self.timings: dict[str, float] = dict.fromkeys(STAGES, 0.0)
        self.counters: Counter[str] = Counter()
        self.focus_object: int | None = None
        self.held: tuple[int, FloatArray] | None = None
        self.support = SupportTracker()
        self.last_component_points: dict[int, FloatArray] = {}
        """The near-zone points each track's components were last computed from (for inspection)."""
        self.last_mask: npt.NDArray[np.int32] | None = None
        """The instance mask of the latest usable frame, as the segmenter made it (for a viewer)."""
        self.views = ViewUnion(self.config.views)
        """Per track, its near-zone views while it stays put (a plug's key rib is hidden from any one)."""
        self._last: SceneGraph | None = None
        self.last_bad_frame = ""
        """Why the latest frame was not folded (``ErrorClass: reason``), or "" if it was."""
        self._last_in: dict[bool, tuple[int, int]] = {}
        """Per camera stream (fixed in the base frame or not), the seq and stamp of its last folded frame: each
        stream must move forward, and a fixed camera's frame may share a stamp with the wrist frame after it."""
        self._last_stamp = -1
        self._seq = 0

    @property
    def plane(self) -> SupportPlane | None:
        """The support plane held now (:class:`~progvlm.edge.spatial.support.SupportTracker`)."""
        return self.support.plane

    def set_held(self, object_id: int | None, T_base_ee_grasp: FloatArray | None = None) -> None:
        """What the controller grasped (a tracked id) and the end-effector pose when it closed; None when
        it holds nothing it knows of (the network then guesses from the gripper state)."""
        self.held = (object_id, np.asarray(T_base_ee_grasp, dtype=np.float64)) if (
            object_id is not None and T_base_ee_grasp is not None) else None

    def set_focus_object(self, object_id: int | None) -> None:
        """Centre the zones on a tracked object (the cloud's current target) instead of the tool."""
        self.focus_object = object_id

    def update(self, frame: RGBDFrame, state: RobotState) -> SceneGraph:
        """Fold one frame into the spatial network and return the scene graph. A frame that cannot be used
        (:class:`~progvlm.common.errors.BadFrameError`) is not folded: the previous graph comes back
        (its ``frame_seq`` is the older frame's) and :attr:`last_bad_frame` says why."""
        if frame.mask is not None and not self.segmenter.reads_camera_mask:
            frame = replace(frame, mask=None)  # no stage may read a renderer's mask unless it is the oracle
        try:
            self._check(frame, state)
            view = self._segments(frame, state)
            self._support(view)
            dets = self._register(view)
        except BadFrameError as exc:
            self.counters[f"bad_frame.{type(exc).__name__}"] += 1
            self.last_bad_frame = f"{type(exc).__name__}: {exc}"
            self.counters["bad_frames"] += 1
            if self.config.frames.on_bad_frame == "raise":
                raise
            return self._last if self._last is not None else empty_scene_graph(
                state.T_base_ee, state.gripper.width_m, state.stamp_ns, self.instruction)
        self.last_bad_frame = ""
        dt_s = 0.0 if self._last_stamp < 0 else max(0, frame.stamp_ns - self._last_stamp) * 1e-9
        self._last_in[frame.fixed] = (frame.seq, frame.stamp_ns)
        self._last_stamp = max(self._last_stamp, frame.stamp_ns)
        self.counters["frames"] += 1
        self.network.predict(view.T_base_ee, state.gripper.is_grasped, self.held)
        labels = self._label(dets)
        fitted = self._envelopes(view, dets, labels)
        self._components(fitted)
        self._age(view, dt_s)
        self._last = self._graph(view, state)
        return self._last

    # --- stages, in order --------------------------------------------------------------

    def _check(self, frame: RGBDFrame, state: RobotState) -> None:
        t = time.process_time()
        check_frame(frame, state, self.config.frames, *self._last_in.get(frame.fixed, (-1, -1)))
        self._tick("check", t)

    def _segments(self, frame: RGBDFrame, state: RobotState) -> _View:
        T_base_ee = frame.T_base_ee if frame.T_base_ee is not None else state.T_base_ee
        T_base_cam = compose_T_base_cam(T_base_ee, frame.T_ee_cam)
        track = self.network.tracks.get(self.focus_object) if self.focus_object is not None else None
        focus = track.envelope.mean.copy() if track is not None else np.asarray(T_base_ee[:3, 3], dtype=np.float64)
        t = time.process_time()
        cfg = self.config.segments
        mask = self.segmenter.segment(frame, T_base_ee)
        depth = np.asarray(frame.depth_m)
        seg = find_segments(mask, depth, cfg)
        if not seg.objects and not seg.background and self.segmenter.reads_camera_mask:
            # A camera's mask with nothing in it is a broken frame; a view the edge segmented itself and
            # found empty (only table, or only the part in the hand) is an observation like any other.
            raise EmptyMaskError("no segment of the mask has usable depth")
        rays = self.rays.rays(frame.K, frame.height, frame.width)
        view = _View(frame, T_base_ee, T_base_cam, focus, mask, depth, depth.reshape(-1), rays, seg)
        self.last_mask = mask
        self._tick("segments", t)
        return view

    def _support(self, view: _View) -> None:
        t = time.process_time()
        self.support.update(view.depth_flat, unclaimed_pixels(view.mask, view.segmentation), view.rays,
                            view.T_base_cam, view.T_base_ee, self.config.frames, self.counters["frames"])
        self._tick("support", t)

    def _register(self, view: _View) -> list[_Detection]:
        cfg, frame, depth_flat = self.config, view.frame, view.depth_flat
        t = time.process_time()
        fx = float(frame.K[0, 0])
        plane = self.support.plane
        up = plane.normal if plane is not None else np.array([0.0, 0.0, 1.0])
        up_off = plane.offset if plane is not None else None
        objects = view.segmentation.objects
        c_idx = np.array([s.centroid_index for s in objects], dtype=np.intp)
        c_points = backproject(depth_flat, view.rays, c_idx, view.T_base_cam)
        zones = zone_of(np.linalg.norm(c_points - view.focus, axis=1), cfg.zones) if objects else np.zeros(0, np.int8)
        if not cfg.dual_layer:  # the paper's w/o-dual-layer ablation: every object is far
            zones[:] = Zone.FAR
        edge_list = edges(cfg.zones).tolist()  # Python scalars: numpy scalar indexing and compares cost µs each
        strides = [
            cfg.registration.max_stride if zone == Zone.FAR else pixel_stride(d_c, fx, edge_list[zone], cfg.registration)
            for d_c, zone in zip(depth_flat[c_idx].tolist(), zones.tolist(), strict=True)
        ]
        # Task pixels come from the instance mask before any projection, each segment at its zone's stride.
        pixels, owner = select_pixels(view.mask, objects, strides)
        # A near-zone object is voxelised at l1 throughout: a plug 5 cm under the tool has its lower
        # half beyond r1, and 4 mm elements there widened its hull and put its envelope 2 mm low.
        regs = register_segments(pixels, owner, len(objects), depth_flat, view.rays, view.T_base_cam, view.focus,
                                 cfg.zones, cfg.registration, zones == Zone.NEAR)
        kept = []
        for s, c_point, zone_k, reg in zip(objects, c_points, zones, regs, strict=True):
            if len(reg.points) < 4:
                self.counters["segments_without_points"] += 1
                continue
            kept.append((s, c_point, Zone(int(zone_k)), reg))
        cuts = [truncated(k[0], frame.height, frame.width) for k in kept]
        dets: list[_Detection] = []
        if kept:
            bounds = np.cumsum([0] + [len(k[3].points) for k in kept])
            points = np.concatenate([k[3].points for k in kept])
            rgb_flat = frame.rgb.reshape(-1, 3)
            rgb = np.take(rgb_flat, np.concatenate([k[3].pixels for k in kept]), axis=0)  # 4x a fancy row index
            feats = describe_segments(points, rgb, bounds, up, up_off, [k[0].n_pixels for k in kept], truncated=cuts)
            for (s, c_point, zone, reg), feat, cut in zip(kept, feats, cuts, strict=True):
                dets.append(_Detection(s, zone, c_point, reg, feat, cut, occluded(view.mask, view.depth, s)))
        self._tick("register", t)
        return dets

    def _label(self, dets: list[_Detection]) -> list[Label]:
        t = time.process_time()
        labels = self.labeler.label([d.features for d in dets], self.instruction)
        self._tick("label", t)
        return labels

    def _envelopes(self, view: _View, dets: list[_Detection], labels: list[Label]) -> list[_Fitted]:
        """Associate each detection to a track; fold in-hand and partial views as votes, refit the rest."""
        t = time.process_time()
        stamp_ns = view.frame.stamp_ns
        centres, spreads = element_spreads([d.reg for d in dets])
        cands = [Candidate(lab.category, lab.task_relevant, centres[k], spreads[k]) for k, lab in enumerate(labels)]
        owners = self.network.associate(cands)
        fitted: list[_Fitted] = []
        for d, lab, owner, cand in zip(dets, labels, owners, cands, strict=True):
            use = self.network.triage(owner, cand, d.truncated, d.occluded)
            held_track = self.network.held_track()
            if use is ViewUse.IN_HAND and held_track is not None:
                self.network.vote_in_hand(held_track, stamp_ns)
                self.counters["in_hand_views"] += 1
                continue
            if use is ViewUse.PARTIAL and owner is not None:
                self.network.vote_partial(owner, lab.category, lab.task_relevant, lab.score, stamp_ns)
                self.counters["truncated_views"] += 1
                continue
            known = self.network.tracks.get(owner) if owner is not None else None
            # The first whole view replaces an envelope built from partial ones.
            prev = known.envelope if known is not None and (known.complete or d.truncated) else None
            held = known is not None and known.grasped
            env, fused = self._fit(view, d, owner, prev, held)
            vote = label_vote(lab.score, d.truncated)
            if owner is None:
                track = self.network.new_track(lab.category, lab.task_relevant, env, stamp_ns, vote)
            else:
                track = self.network.observe(owner, lab.category, lab.task_relevant, env, stamp_ns, vote)
            track.complete = track.complete or not d.truncated
            r, g, b = (int(round(c)) for c in d.features.mean_rgb)
            track.color_rgb = (r, g, b)
            gathered = self.views.add(track.id, fused, d.reg.elements, d.reg.points) if fused is not None else None
            fitted.append(_Fitted(track.id, d, gathered, fused))
        # A grasped part moves with the hand and a dropped track is gone: their unions end.
        self.views.keep({tid for tid, tr in self.network.tracks.items() if not tr.grasped})
        self._tick("envelopes", t)
        return fitted

    def _fit(self, view: _View, d: _Detection, owner: int | None, prev: Envelope | None,
             held: bool) -> tuple[Envelope, Fused | None]:
        """One whole view's envelope: a still near-zone part's over the union of its views, else this view's."""
        cfg = self.config
        edge_by_zone = edges(cfg.zones)
        if d.zone == Zone.NEAR and not held:  # all its elements are l1: a union of them is one grid
            fused = self.views.fit(owner, prev, d.reg.elements, d.reg.points, d.centroid_point, cfg.envelopes,
                                   float(edge_by_zone[Zone.NEAR]), self.support.plane)
            return fused.envelope, fused
        zone = d.zone
        if prev is not None:
            dist = float(np.linalg.norm(d.centroid_point - view.focus))
            zone = zone_with_hysteresis(zone, prev.zone, dist, cfg.zones)
        env, _ = fit(prev, d.reg.elements.centers, d.centroid_point, zone, cfg.envelopes,
                     float(edge_by_zone[zone]), None if held else self.support.plane)
        return env, None

    def _components(self, fitted: list[_Fitted]) -> None:
        t = time.process_time()
        holding = self.network.held_track() is not None
        for f in fitted:
            track, d = self.network.tracks[f.track_id], f.detection
            if d.zone != Zone.NEAR:
                comp.keep_while_still(track)
            elif self.config.components and track.task_relevant:
                comp.survey_near(track, d.reg.points, self.support.plane, gathered=f.gathered, fused=f.fused,
                                 holding=holding, fuse_envelopes=self.config.views.fuse_envelopes)
                self.last_component_points[f.track_id] = d.reg.points
        self._tick("components", t)

    def _age(self, view: _View, dt_s: float) -> None:
        t = time.process_time()
        frame = view.frame
        depth = np.asarray(frame.depth_m)
        self.network.age(frame.stamp_ns, dt_s, lambda p_base: in_view(frame.K, view.T_base_cam, depth, p_base))
        self._tick("network", t)

    def _graph(self, view: _View, state: RobotState) -> SceneGraph:
        t = time.process_time()
        self._seq += 1
        graph = build_scene_graph(
            self.network, focus=view.focus, T_base_ee=view.T_base_ee, gripper_width_m=state.gripper.width_m,
            frame_seq=view.frame.seq, stamp_ns=view.frame.stamp_ns, seq=self._seq, instruction=self.instruction,
            focus_object=self.focus_object if self.focus_object in self.network.tracks else None,
            metric=self.config.relation_metric, zones=self.config.zones, zoned=self.config.dual_layer,
        )
        self._tick("graph", t)
        return graph

    def _tick(self, stage: str, t0: float) -> None:
        self.timings[stage] = time.process_time() - t0
