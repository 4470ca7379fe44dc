"""The demo's command line, turned into the typed settings of one run, checked before anything starts."""

from __future__ import annotations

from pathlib import Path
from typing import Literal, get_args

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from shared.entrypoint import UsageError, tool_parser

TauRule = Literal["patrol-mean", "spare-share"]
#: how the blade spares: over the rarity map's spots only (issue 21), or the whole frame for a hold.
Method = Literal["spots", "frame"]
#: the rarity map's z-rule: z in the grass cells' deviations, or in the views' (issue 31, docs/spots.md).
SpotRule = Literal["capped-deviation", "grass-deviation", "view-deviation", "spare-share"]
#: the simulated camera's preset (shared.lawn.optics): easy, today's top-down view; real, a camera on its mount in changing light
CameraPreset = Literal["easy", "real"]
#: how varied the simulated lawn is (shared.lawn.variety): easy, the lawn as before; real, every look and object on.
LawnLook = Literal["easy", "real"]

DESCRIPTION = """\
Replay the paper's mock-up lawn experiment in software: patrol, then mow a simulated 6 x 4 m
lawn through the real router -> camera -> embedder -> density -> actuator processes (and the
recorder), each a separate process on a private loopback port.

Writes to --out:
  map.png        the lawn after the run: path by blade state, plants preserved and lost
  places.png     the density's place map at the end (share spared, views, since mown, local sigma_D)
  metrics.json   plants preserved, grass mown, sigma_D, tau, decisions, latency, the lawn's report
  lawn.json      the lawn simulator's report, as the camera wrote it
  camera.json    the camera's settings for this run (the simulated lawn and robot)
  biomow_mower_*.mcap  the recording of every message (biomow record info, biomow replay)
  logs/          one log per process          state/  the density's bank (cleared at each start)
Exit codes: 0 done; 1 the run failed or tau was never set (the message says why); 2 a bad option."""


class DemoOptions(BaseModel):
    """What one ``biomow demo`` run does: its length, rate, density knobs, lawn and output folder."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    out: Path = Path("out/demo")
    patrol: int = Field(150, ge=1)
    mow: int = Field(1350, ge=0)
    fps: float = Field(10.0, gt=0, le=100)
    step: float = Field(0.15, gt=0, le=2)
    k: int = Field(10, ge=1)
    tau_rule: TauRule = "spare-share"
    spare_share: float = Field(0.2, gt=0, lt=1)
    method: Method = "spots"
    spot_rule: SpotRule | None = None  # None: the rule the density ships (PatchSettings' tau)
    spot_z: float | None = Field(None, gt=0, le=20)
    spot_share: float | None = Field(None, gt=0, lt=1)
    seed: int = 0
    photos: Path | None = None
    lawn: LawnLook = "real"  # as hard as a real lawn within a view (docs/lawn-simulator.md); easy: the fast look
    camera: CameraPreset = "real"
    progress: bool = True  # a progress bar on a terminal (--no-progress: none)

    @model_validator(mode="after")
    def _patrol_holds_k(self) -> DemoOptions:
        if self.patrol < self.k + 1:
            raise ValueError(
                f"--patrol {self.patrol} cannot set τ: the density needs at least k + 1 = {self.k + 1} patrol views "
                f"(with --k {self.k}); the default is 150"
            )
        return self

    @property
    def frames(self) -> int:
        """Camera frames of the whole run: patrol, then mowing."""
        return self.patrol + self.mow

    @property
    def logs(self) -> Path:
        return self.out / "logs"


def parse_options(argv: list[str] | None = None) -> DemoOptions:
    """The run's options from the command line.

    Raises:
        UsageError: a value that cannot work (range, --out a file, --photos missing or without images).
    """
    parser = tool_parser("demo", DESCRIPTION, raw=True)
    parser.add_argument("--out", type=Path, default=Path("out/demo"), help="output folder (default out/demo; created)")
    parser.add_argument("--patrol", type=int, default=150, help="patrol frames before mowing (default 150; at least k + 1)")
    parser.add_argument("--mow", type=int, default=1350, help="mowing frames (default 1350)")
    parser.add_argument("--fps", type=float, default=10.0, help="camera rate in frames/s (default 10)")
    parser.add_argument("--step", type=float, default=0.15, help="metres driven between frames (default 0.15)")
    parser.add_argument("--k", type=int, default=10, help="neighbours in the density (default 10)")
    parser.add_argument("--tau-rule", default="spare-share", choices=get_args(TauRule), help="τ rule (default spare-share; patrol-mean is the authors' rule)")
    parser.add_argument("--spare-share", type=float, default=0.2, help="with --tau-rule spare-share: share of patrol points that would be spared (default 0.2)")
    parser.add_argument("--method", default="spots", choices=get_args(Method),
                        help="spots (default): the blade lifts only over the rarity map's spare spots; frame: a spared frame "
                        "holds the blade off until its ground has passed (the method before issue 21)")
    parser.add_argument("--spot-rule", default=None, choices=get_args(SpotRule),
                        help="with --method spots: the rarity map's τ rule (default: the one the density ships, capped-deviation: "
                        "--spot-z deviations below the grass and at most --spot-share of the ground; grass-deviation: --spot-z "
                        "alone; view-deviation: --spot-z in the patrol views' deviations; spare-share: --spot-share of the ground; "
                        "docs/spots.md, docs/real-photos.md)")
    parser.add_argument("--spot-z", type=float, default=None,
                        help="with --method spots: how unlike the lawn's grass a cell must be to be spared, in robust deviations "
                        "of its log density (default: the rule's, 2 for capped-deviation; lower spares more)")
    parser.add_argument("--spot-share", type=float, default=None,
                        help="with --method spots: the share of the ground spared at most (capped-deviation, default 0.15) or "
                        "spared (spare-share; --spot-share alone picks spare-share, as before)")
    parser.add_argument("--seed", type=int, default=0, help="lawn and robot seed (default 0)")
    parser.add_argument("--photos", type=Path, default=None,
                        help="compose the lawn from your own photos: files whose path contains 'grass' tile the ground, "
                        "the others become plant patches (see docs/lawn-simulator.md)")
    parser.add_argument("--lawn", default="real", choices=get_args(LawnLook),
                        help="real (default): several grasses, moss, soil, leaves, clippings, plants in bud, closed and half "
                        "hidden, and hedgehogs, toys, a hose and apples, counted when run over; easy: one grass and open "
                        "flowers, the fast look of earlier figures (docs/lawn-simulator.md)")
    parser.add_argument("--camera", default="real", choices=get_args(CameraPreset),
                        help="the simulated camera: real (default), seen in perspective from its mount in changing sun, cloud "
                        "and the mower's shadow, with exposure and colour drift, motion blur and sensor noise, seeded by "
                        "--seed; easy, the ground straight from above with none of these (docs/lawn-simulator.md)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar (none either when stderr is not a terminal)")
    values = vars(parser.parse_args(argv))
    values["progress"] = not values.pop("no_progress")
    try:
        options = DemoOptions(**values)
    except ValidationError as exc:
        err = exc.errors()[0]
        field = str(err["loc"][0]) if err["loc"] else ""
        flag = f"--{field.replace('_', '-')} {values.get(field)}: " if field else ""
        raise UsageError(f"{flag}{err['msg'].removeprefix('Value error, ')}") from None
    check_paths(options)
    return options


def check_paths(options: DemoOptions) -> None:
    """--out a folder (or nothing yet), --photos a folder with images: before any process starts.

    Raises:
        UsageError: naming the path and what is wrong with it.
    """
    if options.out.exists() and not options.out.is_dir():
        raise UsageError(f"--out {options.out} is a file; the demo writes a folder of results")
    if options.photos is not None:
        from shared.lawn.photos import photo_folder_problem

        if (problem := photo_folder_problem(options.photos)) is not None:
            raise UsageError(f"--photos {options.photos}: {problem}")
