"""Service configuration: one pydantic-settings class, environment prefix ``REACT_`` with ``__`` nesting.

``REACT_DATABASE__URL=postgresql://...`` uses that server; without it an embedded PostgreSQL runs in
``REACT_STATE_DIR`` (default ``./var``). Tests build ``Settings`` objects directly.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Literal

from pydantic import BaseModel, Field, SecretStr, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from matcher import MatchMethod, MatchParameters
from react_sg_client.wire import MAX_MESSAGE_BYTES, MAX_OBJECTS, MAX_SNAPSHOT_BYTES, zenoh_config

if TYPE_CHECKING:
    import zenoh


class DatabaseSettings(BaseModel):
    """Where the scene graphs are stored."""

    url: str | None = Field(default=None, description="PostgreSQL URL; None starts the embedded server")
    pool_size: int = Field(default=10, ge=1, le=200)
    read_pool_size: int = Field(
        default=4, ge=1, le=200, description='connections of the event-loop pool that answers "where is"'
    )
    # Off by default: in 2 of 3 loaded test runs a map committed before the kill was missing after the restart,
    # which is not understood yet (see README Reliability).
    embedded_watchdog_s: float = Field(
        default=0.0, ge=0, description="seconds between checks that the embedded server runs (restarted if not); 0: off"
    )


class ZenohSettings(BaseModel):
    """The zenoh side: robots stream sessions in, change sets, events and where-is answers go out."""

    enabled: bool = Field(default=True, description="run the zenoh ingestion worker")
    mode: Literal["peer", "client", "router"] = "peer"
    listen: list[str] = Field(default_factory=lambda: ["tcp/127.0.0.1:7447"], description="endpoints to listen on")
    connect: list[str] = Field(default_factory=list, description="endpoints (routers, peers) to connect to")
    multicast_scouting: bool = Field(default=False, description="find peers by UDP multicast")
    config_file: Path | None = Field(default=None, description="a zenoh JSON5 config these settings amend")
    user: str | None = Field(default=None, description="the service's zenoh user (transport/auth/usrpwd)")
    password: SecretStr | None = Field(default=None, description="the service's zenoh password")
    credentials_file: Path | None = Field(
        default=None,
        description="zenoh's dictionary of who may connect (user:password lines); peers not in it receive nothing",
    )
    max_message_bytes: int = Field(
        default=MAX_SNAPSHOT_BYTES + MAX_MESSAGE_BYTES,
        ge=MAX_MESSAGE_BYTES,
        description="largest zenoh message received; zenoh drops bigger ones before the service sees them",
    )
    prefix: str = Field(default="react", pattern=r"^[A-Za-z0-9_.\-]+(/[A-Za-z0-9_.\-]+)*$", description="key prefix")
    channel_capacity: int = Field(default=256, ge=1, description="samples queued per zenoh channel")
    gate_bytes: int = Field(
        default=256 * 1024 * 1024,
        ge=1,
        description="bytes of puts waiting for the intake's gate (key, token and size checks); more are dropped",
    )
    gate_vouched_messages: int = Field(
        default=256, ge=1, description="puts of senders vouched for their session waiting for the gate, apart"
    )
    gate_vouched_bytes: int = Field(
        default=256 * 1024 * 1024, ge=1, description="bytes of vouched senders' puts waiting for the gate, apart"
    )
    intake_threads: int = Field(default=2, ge=1, le=64, description="threads storing admitted messages, robot by robot")
    robot_queue_messages: int = Field(
        default=1024, ge=1, description="admitted messages of one robot waiting to be stored; more are refused"
    )
    robot_queue_bytes: int = Field(
        default=256 * 1024 * 1024, ge=1, description="bytes of one robot's waiting messages; more are refused"
    )
    queue_bytes: int = Field(
        default=1024 * 1024 * 1024, ge=1, description="bytes of every robot's waiting messages together"
    )
    end_wait_s: float = Field(default=10.0, gt=0, description="how long an end waits for its session's last messages")
    min_move_distance: float = Field(default=0.1, ge=0, description="metres a matched object must travel to be 'moved'")
    token_cache_s: float = Field(
        default=5.0, ge=0, description="seconds a token's key is cached (auth on): how long a revoked key still works"
    )
    receive_nice: int = Field(
        default=0,
        ge=0,
        le=19,
        description="nice levels zenoh's receive threads run below the service (Linux); 0 leaves them",
    )

    def config(self) -> zenoh.Config:
        """The zenoh config of the service (the clients' one builder, fed with these settings)."""
        return zenoh_config(
            mode=self.mode,
            listen=self.listen,
            connect=self.connect,
            multicast_scouting=self.multicast_scouting,
            config_file=None if self.config_file is None else str(self.config_file),
            user=self.user,
            password=None if self.password is None else self.password.get_secret_value(),
            credentials_file=None if self.credentials_file is None else str(self.credentials_file),
            max_message_bytes=self.max_message_bytes,
        )


class MatchingSettings(BaseModel):
    """How sessions are matched when they do not say (``matcher.MatchParameters``; docs/evaluation.md).

    The defaults are react-sg's as chosen on the identity benchmark's tuning scenes: viewpoint whitening with γ
    calibrated at 1.25 σ of the session's own view spread, and an Absent/New cost of 0.5 m for the classes of
    large objects (largest box side ≥ 0.5 m: furniture jitters where it stands, cups and books travel), and the
    in-place rematch: a leftover observation within 0.3 m of a free object of its class, looking like it within
    1.2 γ and with a box of the same size (within 20 %), is that object (an unmoved table seen from other sides;
    the size check keeps the Flat replica's bed, replaced by a lower one where it stood, New).
    The size cue is on at 20 %: boxes with oriented sides (Hydra's OBB, the simulator's) are compared side by
    side, so a cup is not the mug whose place it took (its footprint is 27 % shorter); axis-aligned boxes by
    height and yaw-free footprint bounds (``matcher.geometry``). Raise it, or switch it off, for a mapper whose
    boxes of one object differ by more between sessions. Last, the rematch at 1.2 γ: an observation still left
    over is a free object of its class that looks like it within 1.2 γ (by least travel for classes without an
    Absent/New cost, or anywhere for an absent object that is its nearest look-alike): a mug moved to another
    table whose old object a first session clustered apart, a unique object back elsewhere. View novelty is off
    (it did not help).
    ``method="paper"`` runs the paper's REACT exactly.
    """

    method: Literal["paper", "react-sg"] = "react-sg"
    size_tolerance: float | None = Field(default=0.2, gt=0, le=10, description="relative; None: no size cue")
    unmatched_cost: float | None = Field(default=None, gt=0, description="metres per Absent or New; None: off")
    novelty_ratio: float | None = Field(default=None, gt=1, description="view novelty ratio; None: off")
    unmatched_cost_by_class: dict[str, float] = Field(
        default_factory=dict, description="metres per Absent or New for these classes (overrides the others)"
    )
    unmatched_cost_large: float | None = Field(
        default=0.5, gt=0, description="metres per Absent or New for classes of large objects; None: off"
    )
    large_extent: float = Field(default=0.5, gt=0, description="largest box side (m) from which a class is large")
    whitening: float | None = Field(default=3.0, gt=0, description="viewpoint whitening regulariser; None: off")
    calibrated_threshold: float | None = Field(
        default=1.25, gt=0, description="γ in units of the session's own spread σ when whitening runs"
    )
    in_place_radius: float | None = Field(
        default=0.3,
        gt=0,
        description="metres: a leftover observation this near a free object of its class, looking alike within "
        "in_place_factor × γ, is that object; None: off",
    )
    in_place_factor: float = Field(default=1.2, gt=0, description="how far beyond γ an object in place may look")
    in_place_size_tolerance: float | None = Field(
        default=0.2, gt=0, le=10, description="relative: in-place boxes must agree within it; None: no size check"
    )
    rematch_factor: float | None = Field(
        default=1.2,
        gt=0,
        description="last, a leftover observation looking like a free object of its class within this × γ is "
        "that object, at least travel the class's Absent/New cost allows; None: off",
    )

    @field_validator(
        "size_tolerance",
        "unmatched_cost",
        "novelty_ratio",
        "unmatched_cost_large",
        "whitening",
        "calibrated_threshold",
        "in_place_radius",
        "in_place_size_tolerance",
        "rematch_factor",
        mode="before",
    )
    @classmethod
    def _off(cls, value: object) -> object:
        """``off`` (or ``none``, or empty) switches a cue off: an environment variable cannot say None."""
        if isinstance(value, str) and value.strip().lower() in ("", "off", "none", "null"):
            return None
        return value

    @field_validator("unmatched_cost_by_class")
    @classmethod
    def _positive_costs(cls, value: dict[str, float]) -> dict[str, float]:
        for label, cost in value.items():
            if not label or not cost > 0:
                raise ValueError(
                    f"unmatched_cost_by_class[{label!r}] must be a class name with metres > 0, got {cost!r}"
                )
        return value

    def parameters(self) -> MatchParameters:
        """These defaults as matcher parameters (γ comes from each map)."""
        return MatchParameters(
            method=MatchMethod(self.method),
            size_tolerance=self.size_tolerance,
            unmatched_cost=self.unmatched_cost,
            unmatched_cost_by_class=tuple(sorted(self.unmatched_cost_by_class.items())),
            unmatched_cost_large=self.unmatched_cost_large,
            large_extent=self.large_extent,
            novelty_ratio=self.novelty_ratio,
            whitening=self.whitening,
            calibrated_threshold=self.calibrated_threshold,
            in_place_radius=self.in_place_radius,
            in_place_factor=self.in_place_factor,
            in_place_size_tolerance=self.in_place_size_tolerance,
            rematch_factor=self.rematch_factor,
        )


class AuthSettings(BaseModel):
    """API keys (see service/auth.py)."""

    enabled: bool = Field(default=True, description="off: every caller is an admin (a lab bench, tests)")


class Settings(BaseSettings):
    """Everything the service reads from its environment."""

    model_config = SettingsConfigDict(env_prefix="REACT_", env_nested_delimiter="__", extra="ignore")

    state_dir: Path = Field(default=Path("var"), description="embedded database and other local state")
    host: str = "127.0.0.1"
    port: int = Field(default=8000, ge=0, le=65535)
    log_level: str = "INFO"
    viewer_three_dir: Path | None = Field(
        default=None, description="three.js package folder for the 3D view; unset: node_modules/three of the checkout"
    )
    # Four simulated replicas (docs/evaluation.md), ImageNet-only efficientnet-lite0 at 160 px (V in [0, 2]):
    # identical objects reach V 0.39, the armrest / no-armrest chair pair comes as close as 0.26, so no γ
    # separates all; 0.34..0.40 scores best on all four scenes, 0.38 is its middle.
    default_visual_threshold: float = Field(default=0.38, gt=0, description="γ of new maps")
    default_retention_sessions: int | None = Field(
        default=None,
        ge=0,
        description="retention policy of new maps: keep the frames of their last N applied sessions; None: all",
    )
    retention_after_apply: bool = Field(
        default=False, description="apply a map's retention policy in the background after each applied session"
    )
    embedding_model: str = Field(default="efficientnet-lite0", description="backbone name or checkpoint path")
    torch_threads: int | None = Field(default=None, ge=1, description="intra-op threads of the embedding model")
    preload_model: bool = Field(
        default=True, description="load the default embedding model in the background at start-up"
    )
    max_upload_bytes: int = Field(default=512 * 1024 * 1024, ge=1024, description="largest session upload")
    # What one request may cost. Each limit is checked before the work it bounds: a body's size before it is
    # read, a tar member's size from its header, an upload's pixels from its JSON before any image decodes.
    max_json_bytes: int = Field(
        default=4 * 1024 * 1024, ge=1024, description="largest body of every route but the upload (JSON, the plot)"
    )
    max_unpacked_bytes: int = Field(
        default=1024 * 1024 * 1024, ge=1024, description="most bytes an upload may inflate to (all members together)"
    )
    max_upload_member_bytes: int = Field(
        default=64 * 1024 * 1024, ge=1024, description="largest single file inside an upload"
    )
    max_upload_members: int = Field(default=10_000, ge=1, description="most files and directories in an upload")
    max_upload_pixels: int = Field(
        default=200_000_000, ge=1, description="most frame and mask pixels one upload may decode, all together"
    )
    max_upload_read_s: float = Field(
        default=120.0,
        gt=0,
        description="seconds the upload reader process may spend on one upload; past them it is killed (413)",
    )
    start_upload_reader: bool = Field(
        default=True, description="start the upload reader process in the background at start-up (not on first use)"
    )
    max_session_objects: int = Field(
        default=MAX_OBJECTS, ge=1, description="most objects in one uploaded session (the wire format's cap)"
    )
    max_match_pairs: int = Field(
        default=50_000_000,
        ge=1,
        description="most same-class pairs one upload may give the matcher: per class, session × (session + map)",
    )
    max_attribute_bytes: int = Field(
        default=64 * 1024, ge=16, description="largest attribute value (its JSON text), posted or uploaded"
    )
    database: DatabaseSettings = DatabaseSettings()
    matching: MatchingSettings = MatchingSettings()
    auth: AuthSettings = AuthSettings()
    zenoh: ZenohSettings = ZenohSettings()
