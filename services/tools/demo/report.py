"""The demo's results: the lawn's outcome joined with what the pipeline reported; metrics.json and the summary."""

from __future__ import annotations

import json
from pathlib import Path

from pydantic import BaseModel, ConfigDict, TypeAdapter
from pydantic.dataclasses import dataclass

from shared.details import RarityStats
from shared.launcher import START_ORDER
from shared.lawn import LawnMetrics, format_run_over, protected_run_over
from shared.messages import DensityStats

from services.tools.demo.options import DemoOptions
from services.tools.demo.run import Observed
from services.tools.demo.watch import DecisionCounts


@dataclass(frozen=True, kw_only=True)
class LawnReport(LawnMetrics):
    """lawn.json, as the camera's ``sim`` source writes it at the end: the lawn's metrics and its frame counts."""

    frames: int
    late_blade_answers: int = 0  # frames whose blade answer came after the lock-step wait

    @classmethod
    def read(cls, path: Path) -> LawnReport:
        return TypeAdapter(cls).validate_json(path.read_bytes())


class DemoMetrics(BaseModel):
    """metrics.json: the paper's two outcomes first, then the method, the pipeline's health and the lawn."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    plant_area_preserved: float | None  # of all the lawn's plants, the share not cut (plants never driven over count)
    plant_area_preserved_visited: float | None  # of the plants the blades passed over (on or off), the share not cut
    grass_area_mown: float | None
    coverage: float
    path_length_m: float
    sigma_d_patrol: float | None = None  # σ_D of the bank when the patrol ended; these: None when the density did not answer
    patrol_bank: int | None = None  # points in the bank then (per-place: the places seen)
    sigma_d_end: float | None = None  # σ_D of the bank at the end of the run
    bank_end: int | None = None
    tau: float | None = None
    tau_rule: str | None = None
    tau_share: float | None = None  # spare-share: the share of the patrol bank's points τ spares
    k: int | None = None
    metric: str | None = None
    spared_share: float | None = None  # of the mowing decisions, the share spared
    rarity: RarityStats | None = None  # --method spots: the rarity map's τ, memory and the ground it spared
    frame_decisions: DecisionCounts | None = None  # the density's frame decisions (ρ vs τ), before the rarity map's spots
    decisions: DecisionCounts
    camera_to_blade_latency_ms: dict[str, float]  # p50/p90/p99 from the actuator's last heartbeat
    frames_dropped: dict[str, int]  # by service
    frames: int
    late_blade_answers: int
    wall_time_s: float
    lawn: LawnReport

    @classmethod
    def of(cls, lawn: LawnReport, seen: Observed, wall_time_s: float) -> DemoMetrics:
        actuator = seen.beats.get("actuator")
        d = seen.decisions
        return cls(
            plant_area_preserved=lawn.plant_preserved,
            plant_area_preserved_visited=lawn.plant_preserved_visited,
            spared_share=d.spare / (d.mow + d.spare) if d.mow + d.spare else None,
            grass_area_mown=lawn.grass_mown,
            coverage=lawn.coverage,
            path_length_m=lawn.path_length_m,
            **_method(seen.density),
            decisions=seen.decisions,
            camera_to_blade_latency_ms=actuator.latency_ms if actuator else {},
            frames_dropped={name: seen.beats[name].counters.get("dropped", 0) for name in _start_ordered(seen.beats)},
            frames=lawn.frames,
            late_blade_answers=lawn.late_blade_answers,
            wall_time_s=wall_time_s,
            lawn=lawn,
        )

    def write(self, path: Path) -> None:
        path.write_text(json.dumps(self.model_dump(), indent=2))


def _start_ordered(names) -> list[str]:
    """Services in the order the launcher starts them, others after by name: the summary's order is the same every run
    (the heartbeats' arrival order is not)."""
    rank = {name: i for i, name in enumerate(START_ORDER)}
    return sorted(names, key=lambda name: (rank.get(name, len(rank)), name))


def _method(density: DensityStats | None) -> dict[str, object]:
    """The density's σ_D and τ fields of :class:`DemoMetrics` (left at None when it did not answer)."""
    if density is None:
        return {}
    return {"sigma_d_patrol": density.sigma_d_patrol, "patrol_bank": density.patrol_bank, "sigma_d_end": density.sigma_d,
            "bank_end": density.n, "tau": density.tau, "tau_rule": density.tau_rule, "tau_share": density.tau_share,
            "k": density.k, "metric": density.metric, "rarity": density.rarity,
            "frame_decisions": DecisionCounts(patrol=density.patrol, mow=density.mown, spare=density.spared)}


def _pct(x: float | None) -> str:
    return "n/a" if x is None else f"{100 * x:.1f} %"


def _r(x: float | None, digits: int) -> str:
    return "None" if x is None else f"{round(x, digits):g}"


def _shares(m: DemoMetrics) -> str:
    """What the spare count is a share of; with spots, beside the frame rule's own share (the unit of τ's aim)."""
    if m.rarity is None:
        return f"{_pct(m.spared_share)} of the mowing frames spared"
    said = f"{_pct(m.spared_share)} of the mowing frames hold spare spots"
    f = m.frame_decisions
    if f is None or not f.mow + f.spare:
        return said
    return f"{said}; the frame rule alone spared {f.spare} of {f.mow + f.spare}, {_pct(f.spare / (f.mow + f.spare))}"


def _run_over(lawn: LawnMetrics) -> str:
    """The line on the things that are no plant (a lawn with variety only): passes with the blade on over each kind."""
    if not lawn.objects:
        return ""
    return f"  run over with the blade on: {format_run_over(lawn)}; hedgehogs and toys: {protected_run_over(lawn)} (should be 0)\n"


def summary(m: DemoMetrics, out: Path) -> str:
    """The lines printed at the end of a run."""
    lat = m.camera_to_blade_latency_ms
    d = m.decisions
    bank = f" (bank of {m.patrol_bank} when the patrol ended; {_r(m.sigma_d_end, 3)} at the end, {m.bank_end} points)" \
        if m.patrol_bank is not None else ""
    aim = f", aiming at {_pct(m.tau_share)} of the patrol's views" if m.tau_rule == "spare-share" and m.tau_share is not None else ""
    r = m.rarity
    spots = (f"  rarity map: τ = {_r(r.tau, 5)} ({r.tau_rule}, {r.memory} grass patches); spots in {r.spotted} of {r.judged} "
             f"views, {_pct(r.spared_cell_share)} of the ground they saw spared (the blade lifts only over those)\n") if r else ""
    return (
        f"\nbiomow demo: plants preserved {_pct(m.plant_area_preserved)} ({_pct(m.plant_area_preserved_visited)} of those "
        f"driven over), grass mown {_pct(m.grass_area_mown)} (coverage {_pct(m.coverage)}, {m.path_length_m:.0f} m driven)\n"
        f"  patrol σ_D = {_r(m.sigma_d_patrol, 3)}{bank}, "
        f"τ = {_r(m.tau, 5)} ({m.tau_rule}{aim}, k = {m.k}, {m.metric})\n"
        f"{spots}"
        f"{_run_over(m.lawn)}"
        f"  decisions: {d.patrol} patrol, {d.mow} mow, {d.spare} spare ({_shares(m)}); "
        f"camera→blade latency p50 {lat.get('p50', float('nan')):.1f} ms, p99 {lat.get('p99', float('nan')):.1f} ms\n"
        f"  frames dropped: {m.frames_dropped}; {m.wall_time_s} s wall time\n"
        f"  wrote {out / 'map.png'}, {out / 'metrics.json'}, recording and logs in {out}"
    )


def warnings(m: DemoMetrics, options: DemoOptions) -> list[str]:
    """What the numbers do not say by themselves: τ never set, a spared share far from the rule's aim."""
    if m.tau_rule is None:
        return ["the density service did not answer at the end, so σ_D and τ are unknown (see logs/density.log)"]
    if m.tau is None:
        return [
            f"τ was never set, so the blades stayed off after the patrol: the density's bank held {m.bank_end} points "
            f"(one per place seen) and needs k + 1 = {(m.k or 0) + 1}; patrol longer (--patrol, default 150) or lower --k"
        ]
    out = []
    # τ's aim is a share of frames: compare it with the frame rule's own spares (with spots, not the frames holding spots)
    d = m.decisions if m.rarity is None else m.frame_decisions
    by = "" if m.rarity is None else " by the frame rule alone"
    share = d.spare / (d.mow + d.spare) if d is not None and d.mow + d.spare else None
    if m.tau_rule == "spare-share" and m.tau_share and share is not None and d.mow + d.spare >= 20:
        if not 0.5 <= share / m.tau_share <= 2:
            out.append(
                f"{_pct(share)} of the mowing frames were spared{by}, the rule aims at {_pct(m.tau_share)}: τ is set so that "
                f"share of the patrol bank's {m.patrol_bank} points would be spared, and the mowing frames saw other places "
                f"(the bank held {m.bank_end} at the end); a longer patrol (--patrol, default 150) sets τ on more of the lawn"
            )
    return out


def banner(options: DemoOptions, endpoint: str) -> str:
    """The line printed before the processes start."""
    grass = f"composed from the photos in {options.photos}" if options.photos else None
    if options.lawn == "real":
        lawn = f"real: {grass or 'several grasses'}, moss, soil, leaves, clippings, plant stages, objects"
    else:
        lawn = f"{options.lawn}: {grass or 'one grass, open flowers'}"
    camera = "a real camera's mount, light, blur and noise" if options.camera == "real" else "seen from straight above"
    return (f"biomow demo: simulated 6 × 4 m lawn ({lawn}; {camera}), {options.patrol} patrol + {options.mow} mowing frames at {options.fps:g} fps, "
            f"lock-step ({options.step:g} m a frame whenever the blade has answered: faster than a real mower, the same "
            f"result on any machine); router {endpoint}; output {options.out}")
