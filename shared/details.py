"""The typed details of a ``<service>/stats`` answer: one frozen model per service, told apart by its tag.

They travel inside :class:`shared.messages.Stats` (and the density's control :class:`Reply`),
which carry the schema and version; a reader decoding a ``Stats`` gets the service's model.
"""

from __future__ import annotations

from typing import Annotated, Literal, Union

from pydantic import BaseModel, ConfigDict, Field

from shared.actions import BladeReason, Stage


class Detail(BaseModel):
    """Base of a typed stats detail: frozen, strict about unknown fields.

    Each service's detail names itself in its ``service`` tag, so a reader decoding a
    :class:`Stats` gets that service's model (a tagged union, like the settings' backends).
    """

    model_config = ConfigDict(extra="forbid", frozen=True)


class CameraStats(Detail):
    """``camera/stats`` detail: how far the camera got, from which source, at which rate."""

    service: Literal["camera"] = "camera"
    seq: int = Field(ge=0, description="seq of the next frame, i.e. frames published so far")
    source: str = Field(max_length=64, description="source backend (its settings' `type` tag)")
    fps: float = Field(ge=0, description="target publish rate (travel: the ceiling); 0 = as fast as the source gives")
    capture: str = Field(
        default="clock", max_length=64,
        description="how frames are taken now: travel, clock (set so), clock (no pose), clock (lock-step drive)",
    )
    travelled_m: float = Field(default=0.0, ge=0, description="distance the camera saw the mower drive (its poses' path)")
    frames_by_travel: int = Field(default=0, ge=0, description="frames taken for distance driven")
    frames_by_turn: int = Field(default=0, ge=0, description="frames taken when driving on in a new heading after a turn")
    frames_by_floor: int = Field(default=0, ge=0, description="frames taken by the floor rate (blade may be on, little travel)")
    frames_by_clock: int = Field(default=0, ge=0, description="frames taken by the clock (capture = clock, or no pose)")


class EmbedderStats(Detail):
    """``embedder/stats`` detail: which backbone (and weights) the embeddings come from."""

    service: Literal["embedder"] = "embedder"
    backbone: str = Field(min_length=1, max_length=64)
    weights_hash: str = Field(min_length=1, max_length=128)
    dim: int = Field(gt=0, le=65536, description="embedding length")


class PlaceFigure(BaseModel):
    """One place of the biodiversity map (``density/stats``): what the density saw and did there."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    x: float = Field(allow_inf_nan=False, description="cell centre, metres, lawn frame")
    y: float = Field(allow_inf_nan=False, description="cell centre, metres, lawn frame")
    visits: int = Field(ge=0, description="views of the place, patrol included")
    mown: int = Field(ge=0, description="mow decisions there")
    spared: int = Field(ge=0, description="spare decisions there")
    last_seen_s: float | None = Field(default=None, description="time of the last view (seconds, the core's clock)")
    last_mown_s: float | None = Field(default=None, description="time of the last mow decision; None: never")
    last_density: float | None = Field(default=None, description="ρ of the last mow-stage view")
    local_sigma_d: float | None = Field(default=None, description="σ_D of the latest views within one cell around it")


class RarityStats(BaseModel):
    """The rarity map's side of ``density/stats`` (with patches on): its τ, its memory and what it spared."""

    model_config = ConfigDict(extra="forbid")
    tau: float | None = Field(default=None, description="the map's τ; None until patrol ends")
    tau_rule: str = Field(max_length=32, description="how it is set (grass-deviation, spare-share, fixed, patrol-mean)")
    memory: int = Field(ge=0, description="grass patches in the memory")
    judged: int = Field(ge=0, description="views judged by the map while mowing")
    spotted: int = Field(ge=0, description="of them, views with at least min_cells spared cells")
    spared_cell_share: float | None = Field(default=None, description="share of the judged ground (cells) spared")
    session_share: float | None = Field(
        default=None, description="share of the ground judged this session spared (since the session's first view or the "
        "aim's last change); None before a view is judged")
    session_cells: int = Field(default=0, ge=0, description="cells judged this session, what session_share is a share of")
    aim_share: float | None = Field(
        default=None, description="the share τ aims to spare (spare-share: an operator's tau-share or the settings'); None: "
        "another rule (grass-deviation) aims at no share")


class DensityStats(Detail):
    """``density/stats`` detail: stage, bank size, τ, σ_D, the method's settings and the counts."""

    service: Literal["density"] = "density"
    stage: Stage
    n: int = Field(ge=0, description="embeddings in the bank")
    dim: int | None = Field(default=None, description="embedding length; None before the first embedding")
    tau: float | None = Field(default=None, description="threshold τ; None until patrol ends")
    sigma_d: float | None = Field(default=None, description="global deviation σ_D of the bank; None while it is empty")
    sigma_d_patrol: float | None = Field(default=None, description="σ_D of the bank when the patrol ended; None before (or unknown)")
    patrol_bank: int | None = Field(default=None, ge=0, description="points in the bank when the patrol ended and τ was first set")
    k: int = Field(gt=0, description="neighbours in the density ρ")
    metric: str = Field(max_length=32, description="l2 or cosine")
    tau_rule: str = Field(max_length=32, description="how τ is set (patrol-mean, fixed, spare-share)")
    tau_share: float | None = Field(default=None, description="spare-share: the share in force (an operator's tau-share, else the settings')")
    policy: str = Field(max_length=32, description="how the bank is updated while mowing")
    index: str = Field(max_length=32, description="neighbour index type")
    backbone: str | None = Field(default=None, description="backbone the bank was built with")
    weights_hash: str | None = Field(default=None, description="its weights; None before the first embedding")
    quarantined: int = Field(ge=0, description="journal records set aside at start-up")
    patrol: int = Field(ge=0, description="embeddings taken during patrol")
    mown: int = Field(ge=0, description="mow decisions")
    spared: int = Field(ge=0, description="spare decisions while mowing")
    overruled: int = Field(default=0, ge=0, description="of the mow decisions, rare views mown by overgrowth or chance")
    cell_m: float = Field(default=0.5, gt=0, description="side of a place, metres")
    places: list[PlaceFigure] = Field(default_factory=list, description="the biodiversity map: every place seen")
    rarity: RarityStats | None = Field(default=None, description="the rarity map's figures; None without patches")
    camera_model: str | None = Field(
        default=None, max_length=600, description="which camera model places the rarity map's cells (settings, the camera's own), "
        "or why none can (the views are then spared whole)",
    )


class ActuatorStats(Detail):
    """``actuator/stats`` detail: the relay's actual state, why, and which backend drives it."""

    service: Literal["actuator"] = "actuator"
    on: bool
    reason: BladeReason
    relay: str = Field(max_length=32, description="relay backend (its settings' `type` tag)")


class RecorderStats(Detail):
    """``recorder/stats`` detail: where it writes, how much per key, and what the disk refused."""

    service: Literal["recorder"] = "recorder"
    directory: str
    file: str | None = Field(default=None, description="the open file; None between files")
    state: str = Field(max_length=64, description="recording, or disk-full / write-error while samples are lost")
    problem: str | None = Field(default=None, description="what the disk said, while it refuses")
    files_closed: int = Field(ge=0)
    files_kept: int = Field(ge=0, description="own files on disk that retention still keeps")
    messages: int = Field(ge=0, description="samples written")
    per_key: dict[str, int] = Field(default_factory=dict, description="samples written per key")
    dropped_recorded: int = Field(ge=0, description="drops written into the recording as drop records")
    lost_to_disk: int = Field(ge=0, description="samples the disk refused")
    free_bytes: int | None = Field(default=None, description="room left on the filesystem; None: unknown")


class RouterRefusal(Detail):
    """Messages the router's access control refused, of one kind: who, what, on which key, how often."""

    identity: str = Field(max_length=256, description="the certificate's common name or user name ('?' for a TLS handshake)")
    action: str = Field(max_length=64, description="zenoh's word for it: Put, Query, Declare Subscriber, …, or tls")
    key: str = Field(max_length=1024, description="the key expression (for tls: the handshake's error)")
    count: int = Field(ge=1)


class RouterStats(Detail):
    """``router/stats`` detail: the bus it runs and what it refused (the refused client only sees silence)."""

    service: Literal["router"] = "router"
    secure: bool = Field(description="mutual TLS and access control")
    counting: bool = Field(description="whether refusals are counted (a secure router in its own process)")
    refused: list[RouterRefusal] = Field(default_factory=list, description="the most frequent kinds, most first")
    tls_refusals: list[str] = Field(default_factory=list, description="the newest refused handshakes' errors")


#: the detail of any service's stats, told apart by its ``service`` tag.
ServiceStats = Annotated[
    Union[CameraStats, EmbedderStats, DensityStats, ActuatorStats, RecorderStats, RouterStats], Field(discriminator="service")
]
