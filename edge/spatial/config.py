"""Validated settings for every stage of the spatial pipeline, with wrist-camera defaults.

Each stage has its own model; :class:`SpatialConfig` groups them. A bad value
raises :class:`~progvlm.common.errors.ConfigError` when the model is built (see
:mod:`progvlm.common.config`), naming the field, its range and the value:
``SpatialConfig.zones.r1_m must be in (0, 1], got -0.3``.

Defaults, for a RealSense D405-class camera on the FR3 wrist (about 0.1 m
behind the tool centre point, objects 0.1-0.5 m away):

====================  ========  ==============================================================
setting               default   why
====================  ========  ==============================================================
zones.r1_m            0.06      fine-manipulation radius (the paper's τ = r1): about one gripper
                                opening plus the approach; inside it depth noise is ~0.2 mm, so
                                1 mm elements are above the noise
zones.r2_m            0.60      from the ready pose (tool 0.49 m over the table) the workspace
                                is 0.45-0.65 m from the tool; 0.6 m keeps what the camera measures
                                well (D405 noise grows as z², ~3 mm at 0.5 m) in the mid zone and
                                leaves the far zone (centroid only) to what it does not
zones.l1_m            0.001     the paper's 1 mm component grid (radial clearances are 0.4 mm)
zones.l2_m            0.004     mid-zone goal is a 5 mm centre; 4 mm elements cost 1/64 of 1 mm
zones.l3_m            0.016     far zone keeps only centroids; 16 mm elements only for obstacles
envelopes.sigma_scale 3.0       the enclosing ellipsoid is the 3σ surface of Σ. A box's MVEE has
                                semi-axes √3× its half-extents, which is 3σ of the solid box, so Σ
                                is then the part's own covariance; two boxes face to face give
                                d_ij ≈ 2.45 ("contact"). With 2σ, truss bars 10 cm apart read as
                                in contact (77% agreement with sim contacts vs 100% at 3σ)
envelopes.unit_sigma  0.02      the paper's "Σ = I" in units of (20 mm)², a small part's size
registration.samples  1.5       pixels per element edge: stride 2 at 0.5 m for 4 mm elements;
                                1.0 halves the rays but sparser elements trigger more refits
envelopes.gamma       16.0      Mahalanobis² gate: 4σ, i.e. 1.33× the envelope's semi-axes, so a
                                part that moved a little is still followed
====================  ========  ==============================================================
"""

from __future__ import annotations

from typing import Literal

from progvlm.common.config import Config
from pydantic import Field, model_validator


class ZoneConfig(Config):
    """Three concentric zones around the interaction focus and their cubic element edges."""

    r1_m: float = Field(0.06, gt=0.0, le=1.0)
    """Near zone: distance < r1."""
    r2_m: float = Field(0.60, gt=0.0, le=5.0)
    """Mid zone: r1 <= distance < r2; far zone beyond."""
    l1_m: float = Field(0.001, ge=1e-4, le=0.1)
    l2_m: float = Field(0.004, ge=1e-4, le=0.2)
    l3_m: float = Field(0.016, ge=1e-4, le=0.5)

    @model_validator(mode="after")
    def _ordered(self) -> ZoneConfig:
        if not self.r1_m < self.r2_m:
            raise ValueError(f"r1_m must be less than r2_m, got r1_m={self.r1_m} and r2_m={self.r2_m}")
        if not self.l1_m < self.l2_m < self.l3_m:
            raise ValueError(f"element edges must satisfy l1_m < l2_m < l3_m, got {self.l1_m}, {self.l2_m}, {self.l3_m}")
        return self


class SegmentConfig(Config):
    min_pixels: int = Field(40, ge=1, le=1_000_000)
    """Segments with fewer pixels (at full resolution) are ignored."""
    background_fraction: float = Field(0.2, gt=0.0, le=1.0)
    """A segment covering more of the image than this is the support surface, not an object."""
    fallback_plane_m: float = Field(0.004, gt=0.0, le=0.05)
    """Depth-clustering fallback: pixels this far above the dominant plane are object pixels."""
    fallback_edge_rel: float = Field(0.02, gt=0.0, le=1.0)
    """Depth-clustering fallback: a jump of this fraction of the depth between neighbours is an edge."""


class MaskConfig(Config):
    """The class-agnostic RGB-D segmenter (:mod:`~progvlm.edge.spatial.rgbd_masks`)."""

    plane_m: float = Field(0.004, gt=0.0, le=0.05)
    """A pixel this close to the support plane (plus the depth noise, ``plane_noise_per_m2`` · z²) is support."""
    plane_noise_per_m2: float = Field(0.01, ge=0.0, le=1.0)
    """Stereo noise grows as z²: the plane band widens by this times the squared depth (5 mm more at 0.7 m)."""
    edge_rel: float = Field(0.015, gt=0.0, le=1.0)
    """A depth jump of this fraction of the depth between neighbours is an edge between surfaces."""
    colour_delta_e: float = Field(18.0, gt=0.0, le=200.0)
    """Neighbours further apart than this in CIELAB (ΔE*ab) may be two objects ..."""
    shading_deg: float = Field(8.0, ge=0.0, le=90.0)
    """... unless their linear-RGB vectors are within this angle: the same paint under other light."""
    min_pixels: int = Field(40, ge=1, le=1_000_000)
    """Components with fewer pixels are dropped (speckle, flying pixels)."""
    track_gate_m: float = Field(0.04, gt=0.0, le=1.0)
    """A component keeps the id of the track whose centroid it is this close to (base or tool frame)."""


class RegistrationConfig(Config):
    samples_per_element: float = Field(1.5, ge=0.5, le=16.0)
    """Pixels sampled per element edge: the pixel stride is l / (samples · pixel footprint)."""
    max_stride: int = Field(8, ge=1, le=32)
    min_samples: int = Field(150, ge=1, le=100_000)
    """A segment's stride is lowered until about this many of its pixels are sampled: at the far
    zone's stride a 13 cm fixture 0.7 m away gave 40 samples, and 16 mm elements left 16 points of
    them (the rest isolated), too few to measure its footprint (it read 5 cm long) for the labeler."""
    mad_k: float = Field(4.0, ge=1.0, le=20.0)
    """Depth outliers along the rays: beyond the median ± mad_k · 1.4826 · MAD ..."""
    depth_band_m: float = Field(0.03, ge=0.0, le=1.0)
    """... or beyond ± depth_band_m, whichever is wider (an object's own depth extent)."""
    neighbour_radius: float = Field(1.0, ge=1.0, le=4.0)
    """1: the 6 face neighbours; ≥ √3: all 26."""
    min_neighbours: int = Field(1, ge=0, le=26)
    """An element with fewer occupied neighbours within neighbour_radius edges is isolated and removed."""


class EnvelopeConfig(Config):
    gamma: float = Field(16.0, ge=1.0, le=400.0)
    """Mahalanobis² gate of the envelope update."""
    alpha: float = Field(0.5, ge=0.0, lt=1.0)
    """Centre smoothing: mu_t = alpha·mu_{t-1} + (1 - alpha)·centre_t."""
    sigma_scale: float = Field(3.0, ge=1.0, le=6.0)
    """The enclosing ellipsoid is the sigma_scale-σ surface of the published covariance."""
    unit_sigma_m: float = Field(0.02, ge=1e-4, le=1.0)
    """The unit envelope is Σ = unit_sigma_m² · I."""
    tol_near: float = Field(1e-3, ge=1e-6, le=0.1)
    """Khachiyan duality gap in the near zone: volume within (1 + tol)^{3/2} of the optimum."""
    tol_mid: float = Field(1e-2, ge=1e-6, le=0.5)
    delta_mid_m: float = Field(0.002, ge=0.0, le=0.1)
    """Mid zone converges when the centre moves less than this between refits ..."""
    eps_mid: float = Field(0.05, ge=0.0, le=1.0)
    """... and ‖ΔΣ‖_F / ‖Σ‖_F is below this; a converged envelope is only re-checked, not refit.
    Relative, unlike the paper's absolute ε, so one value serves a 16 mm plug and a 120 mm bar."""
    eps_max: float = Field(0.01, ge=0.0, le=1.0)
    """Near zone: ‖ΔΣ‖_F / ‖Σ‖_F below this counts as converged."""
    gate_iterations: int = Field(6, ge=1, le=20)
    """Gate-fit rounds per frame so a new envelope can grow from the unit size to the object."""
    support_completion: bool = True
    """Extend resting objects down to the support plane (a single view only sees their top)."""
    support_gap_m: float = Field(0.08, ge=0.0, le=0.5)
    """Only objects whose lowest visible point is this close to the support are completed
    (a camera above a 36 mm bar may see nothing but its top face)."""


class ViewUnionConfig(Config):
    """The union of a still object's near-zone views (:mod:`~progvlm.edge.spatial.view_union`)."""

    fuse_envelopes: bool = True
    """Fit a still object's near-zone envelope over the union of its views (False: this view alone)."""
    still_m: float = Field(0.003, gt=0.0, le=0.05)
    """An object whose single-view envelope centre stays this close (along the support) to where its
    union started has not moved. Views of a still plug from around it put it within 1 mm; a nudge
    that moves it further restarts the union."""
    min_frames: int = Field(2, ge=1, le=100)
    """An earlier frame's element joins the fit once seen in this many frames (speckle is seen once)."""
    max_elements: int = Field(60_000, ge=100, le=1_000_000)
    """Elements kept per union (the least recently seen go first): a 12 cm bar's surface is ~20k."""
    max_points: int = Field(20_000, ge=100, le=1_000_000)
    """Raw points kept per union for the component analysis (the newest)."""


class NetworkConfig(Config):
    assoc_gamma: float = Field(25.0, ge=1.0, le=1e4)
    """Mahalanobis² gate of a detection joining a track."""
    assoc_max_m: float = Field(0.06, gt=0.0, le=1.0)
    """A detection never joins a track whose centre is farther than this."""
    confidence_tau_s: float = Field(5.0, ge=0.01, le=3600.0)
    """Out-of-view confidence decays as exp(-age / tau)."""
    in_view_miss_tau_s: float = Field(0.5, ge=0.01, le=3600.0)
    """A track in view but not detected decays faster."""
    min_confidence: float = Field(0.05, ge=0.0, le=1.0)
    grasp_radius_m: float = Field(0.05, gt=0.0, le=0.3)
    """At grasp time the task object nearest to the tool, within this radius, is taken as grasped."""


class FrameConfig(Config):
    min_valid_fraction: float = Field(0.05, ge=0.0, le=1.0)
    """A frame with a smaller fraction of finite, positive depth is rejected."""
    max_state_skew_ms: float = Field(100.0, ge=0.0, le=10_000.0)
    """Frame and robot-state stamps must agree within this, unless the frame carries T_base_ee."""
    on_bad_frame: Literal["raise", "skip"] = "skip"
    min_depth_m: float = Field(0.05, ge=0.0, le=10.0)
    max_depth_m: float = Field(3.0, gt=0.0, le=20.0)


class SpatialConfig(Config):
    zones: ZoneConfig = ZoneConfig()
    segments: SegmentConfig = SegmentConfig()
    mask: str = "oracle"
    """The segmenter (:data:`~progvlm.edge.spatial.masks.SEGMENTERS`): ``rgbd`` segments from colour and
    depth; ``oracle`` takes the camera's own mask (the simulator's renderer's), or ``rgbd``'s for a camera
    without one. ``oracle`` stays the default until the paper's tasks succeed on ``rgbd`` (see
    docs/architecture.md, "Instance masks")."""
    masks: MaskConfig = MaskConfig()
    registration: RegistrationConfig = RegistrationConfig()
    envelopes: EnvelopeConfig = EnvelopeConfig()
    network: NetworkConfig = NetworkConfig()
    views: ViewUnionConfig = ViewUnionConfig()
    frames: FrameConfig = FrameConfig()
    components: bool = True
    """Compute near-zone component summaries (bores, slots)."""
    dual_layer: bool = True
    """False is the paper's "w/o dual-layer" ablation: every object is its centroid pixel's 3D point
    (the far-zone unit envelope), so no zones, no fitted envelopes and no component voxels."""
    relation_metric: Literal["lambda_max", "directional"] = "lambda_max"
    """d_ij's denominator: the paper's λ_max(Σi + Σj), or the variance along the centre line."""
