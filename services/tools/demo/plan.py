"""What each service is told for a demo run: command-line overrides on top of its defaults.

The bus endpoint is not here: the :class:`~shared.launcher.ProcessGroup` hands it to every process.
"""

from __future__ import annotations

import json
from typing import Any

from shared.density.settings import PatchSettings
from shared.lawn import OpticsSettings, SimSourceSettings, VarietySettings, view_footprint

from services.tools.demo.options import DemoOptions


#: spots: where the sim's blade is judged, every 3 cm (the actuator answers each pose; lock-step).
SUBSTEP_M = 0.03
#: the spot planner for the demo's robot: in lock-step the blade is judged at the exact pose and switched
#: before the robot moves on, so no latency or relay time is allowed for, only the 3 cm between checks.
DEMO_PLANNER = {"latency_s": 0.0, "relay_s": 0.0, "slack_m": 0.01, "step_m": SUBSTEP_M}
#: the lock-step drive moves the robot as fast as the actuator answers (metres a second of wall time), so the
#: pose checks' speed and turn limits, and the relay's limits in time, do not apply to it: they are for real time.
LOCKSTEP_POSE = {"max_speed_mps": None, "max_turn_deg_s": None}
LOCKSTEP_RELAY = ["--set", "safety.min_off_s=0", "--set", "safety.max_on_per_min=10000"]


#: --spot-z where the rule needs a z and none is given: the shipped rule's, and each other rule's measured one (docs/spots.md)
SPOT_Z = {"capped-deviation": 2.0, "grass-deviation": 6.0, "view-deviation": 1.5}


def spot_rule(options: DemoOptions) -> dict | None:
    """The rarity map's τ from --spot-rule/--spot-z/--spot-share; None: none given, the density's own (the shipped rule)."""
    rule, z, share = options.spot_rule, options.spot_z, options.spot_share
    if rule is None and z is None and share is None:
        return None
    shipped = PatchSettings().tau
    if rule is None:  # --spot-share alone spares that share (as before); --spot-z tunes the shipped rule
        rule = "spare-share" if z is None else shipped.rule
    if rule == "spare-share":
        return {"rule": rule, "share": share if share is not None else 0.15}
    tau = {"rule": rule, "z": z if z is not None else SPOT_Z[rule]}
    if rule == "capped-deviation":
        tau["share"] = share if share is not None else getattr(shipped, "share", 0.15)
    return tau


def sim_source(options: DemoOptions) -> SimSourceSettings:
    """The camera's simulated lawn and robot, seeded, with map.png and lawn.json going to ``--out``."""
    substep = SUBSTEP_M if options.method == "spots" else None
    base = SimSourceSettings(step_m=options.step, out_dir=options.out.resolve(), substep_m=substep)
    photos = options.photos.resolve() if options.photos else None
    sim = base.sim.model_copy(update={
        "lawn": base.sim.lawn.model_copy(update={"seed": options.seed, "photos_dir": photos,
                                                 "variety": VarietySettings.model_validate(options.lawn)}),
        "robot": base.sim.robot.model_copy(update={"seed": options.seed}),
        "view": base.sim.view.model_copy(update={"optics": OpticsSettings(preset=options.camera, seed=options.seed)}),
    })
    return base.model_copy(update={"sim": sim})


def camera_settings(options: DemoOptions, source: SimSourceSettings) -> dict[str, Any]:
    """The camera's settings file; the camera process validates it (a tool does not import a service)."""
    return {"source": source.model_dump(mode="json"), "fps": options.fps, "max_frames": options.frames}


def service_overrides(options: DemoOptions) -> dict[str, list[str]]:
    """Arguments per service name; also writes the camera's settings file into ``--out``."""
    out = options.out.resolve()
    source = sim_source(options)
    camera_file = out / "camera.json"
    camera_file.write_text(json.dumps(camera_settings(options, source), indent=2))
    # Hold the blades off after a spare until the spared ground has passed under them.
    hold_s = (source.spare_hold_frames() + 1) / options.fps
    tau = {"rule": "patrol-mean"} if options.tau_rule == "patrol-mean" else {"rule": "spare-share", "share": options.spare_share}
    spots = options.method == "spots"
    spot_tau = spot_rule(options)
    patches = {} if spot_tau is None else {"tau": spot_tau}
    near, far = view_footprint(source.sim.view)  # the frame bank's place: the middle of the ground the camera sees
    return {
        "router": [],
        "actuator": ["--set", f"safety.spare_hold_s={hold_s:.3f}", "--set", "safety.deadman_s=1.0",
                     "--set", "safety.max_age_s=1.0",
                     *(["--set", f"spots={json.dumps({'planner': DEMO_PLANNER, 'pose': LOCKSTEP_POSE, 'answer_poses': True})}", *LOCKSTEP_RELAY]
                       if spots else [])],
        "density": ["--set", f"state_dir={json.dumps(str(out / 'state'))}", "--set", f"patrol.switch_after_n={options.patrol}",
                    "--set", f"density.k={options.k}", "--set", f"density.tau={json.dumps(tau)}",
                    *(["--set", f"places.view_ahead_m={(near + far) / 2:.4f}"] if options.camera != "easy" else []),
                    *(["--set", f"patches={json.dumps(patches)}", "--set", f"pose={json.dumps(LOCKSTEP_POSE)}"] if spots else [])],
        "embedder": ["--set", "backbone.type=efficientnet-lite0", "--set", "backbone.threads=1",
                     *(["--set", "view=whole", "--set", "patches=true"] if spots else [])],
        "recorder": ["--set", f"directory={json.dumps(str(out))}", "--set", "key=**"],
        "camera": ["--config", str(camera_file)],
    }
