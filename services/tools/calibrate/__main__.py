"""``biomow calibrate --photo PHOTO --image-points ... --ground-points ...``: the camera-to-ground homography, checked.

See DESCRIPTION below and docs/robot-guide.md ("Calibrate the camera to the ground").
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from shared.entrypoint import UsageError, exit_now, output_file, run_tool, tool_parser

DESCRIPTION = """\
Map the mower camera's image onto the ground: four marks on the ground (pegs, bottle caps) at
measured places ahead of the blade, their positions in a photo from the mounted camera, and the
plane-to-plane map (homography) through them. The density service uses it to put the rarity
map's 14 x 14 cells on the ground (the spots it spares).

Writes a picture (--out) of the photo with a ground grid every --grid-cm (lines of constant
forward and right distance, in metres from the blade centre), the rarity cells and the four
points drawn over it, beside the photo laid on the ground seen from above: check that the grid
lies on the ground. Prints the [camera] block (with the photo's frame size), the view's footprint
and the cells' sizes (as TOML comments); --save FILE writes the block as the camera's model file:
set model_file = FILE in the camera's settings and the camera publishes it on camera/model, where
the density service takes it.

Points: u,v in 0..1 across and down the photo (or pixels with --pixels); forward,right in metres
(forward > 0 ahead of the blade centre, right > 0 to its right), in the same order, round the
shape: far-left, far-right, near-right, near-left. Or --config FILE with a [camera] block.
Without --photo (or with --demo) the simulator's camera view is used, with four orange marks
painted on its lawn as the points unless you give others: try it offline."""

EXAMPLE = """\
example:
  biomow calibrate --photo frame.jpg --out calib.png \\
      --image-points 0.18,0.22 0.83,0.21 0.95,0.88 0.06,0.9 \\
      --ground-points 0.60,-0.20 0.60,0.20 0.25,0.15 0.25,-0.15 --save /etc/biomow/camera-model.toml
  biomow calibrate --demo --out calib.png"""


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = tool_parser("calibrate", DESCRIPTION, raw=True)
    p.epilog = EXAMPLE
    p.add_argument("--photo", type=Path, help="a frame from the mower's camera as mounted, at its configured size")
    p.add_argument("--demo", action="store_true", help="use the simulator's rendered camera view instead of a photo (the default without --photo)")
    p.add_argument("--image-points", nargs="+", metavar="U,V", help="the four marks in the photo: 0..1 across and down (pixels with --pixels)")
    p.add_argument("--ground-points", nargs="+", metavar="F,R", help="the same four marks on the ground: forward, right metres from the blade centre")
    p.add_argument("--pixels", action="store_true", help="--image-points are pixel x,y in the photo, not 0..1")
    p.add_argument("--config", type=Path, help="a density settings file (.toml/.json) whose [camera] block gives the points")
    p.add_argument("--grid-cm", type=float, default=10.0, help="spacing of the ground grid drawn, cm (default 10)")
    p.add_argument("--save", type=Path, help="also write the [camera] block as the camera's model file (TOML; the camera "
                   "service's model_file); its folder is created")
    p.add_argument("--out", type=Path, default=Path("calib.png"), help="picture to write (default calib.png; .png or .jpg; "
                   ".png is added to a name without a suffix; its folder is created)")
    return p.parse_args(argv)


@dataclass(frozen=True)
class Job:
    """A checked command line: the photo and the four pairs, before any geometry."""

    photo: np.ndarray      # H × W × 3 uint8 BGR
    source: str            # what the photo and the points are, for the output
    image: np.ndarray      # (4, 2) u, v
    ground: np.ndarray     # (4, 2) forward, right metres
    notes: tuple[str, ...] = ()


def _read_photo(path: Path) -> np.ndarray:
    import cv2

    if not path.is_file():
        raise UsageError(f"--photo {path} does not exist" if not path.exists() else f"--photo {path} is not a file")
    # EXIF orientation ignored, as the camera and embedder see the frame.
    photo = cv2.imread(str(path), cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION)
    if photo is None:
        raise UsageError(f"--photo {path}: cannot read it as an image (give a .jpg or .png frame from the mower's camera)")
    return photo


def plan(args: argparse.Namespace) -> Job:
    """The photo and the four pairs the command line names, read and checked (no geometry yet).

    Raises:
        UsageError, PointsError, shared.config.ConfigError: what cannot work, and how to fix it.
    """
    from services.tools.calibrate.geometry import camera_points
    from services.tools.calibrate.points import parse_pairs, to_unit
    from shared.ground import HomographyModel, ViewModel

    given = args.image_points is not None or args.ground_points is not None
    if args.photo is not None and args.demo:
        raise UsageError("--demo draws on the simulator's view: give --photo or --demo, not both")
    if args.config is not None and given:
        raise UsageError("give the four points either with --image-points/--ground-points or in --config, not both")
    if given and (args.image_points is None or args.ground_points is None):
        raise UsageError("give both --image-points and --ground-points, four each, in the same order")
    if args.pixels and args.image_points is None:
        raise UsageError("--pixels is for --image-points (a [camera] block's image_points are always 0..1)")
    if not args.grid_cm > 0:
        raise UsageError(f"--grid-cm {args.grid_cm:g}: give a spacing above 0 cm, e.g. --grid-cm 10")
    notes: list[str] = []
    camera = ViewModel()
    if args.config is not None:
        from services.tools.calibrate.config import load_camera

        camera, named = load_camera(args.config)
        if not named:
            notes.append(f"{args.config} has no [camera] block: the density service takes the camera's own model "
                         "(the sim's: its view rectangle, shown here)")
    demo = args.photo is None
    if demo:
        from services.tools.calibrate.demo import demo_view

        photo, marks_image, marks_ground = demo_view(camera if isinstance(camera, ViewModel) else ViewModel())
    else:
        photo = _read_photo(args.photo)
    what = "the simulator's camera view (--demo)" if demo else str(args.photo)
    if given:
        image, ground = parse_pairs(args.image_points, "--image-points"), parse_pairs(args.ground_points, "--ground-points")
        if args.pixels:
            image = to_unit(image, (photo.shape[1], photo.shape[0]))
        points = "points from the command line"
    else:
        if not demo and args.config is None:
            raise UsageError("give the four points: --image-points U,V x4 and --ground-points F,R x4, or --config FILE "
                             "with a [camera] block (or leave out --photo to try the simulator's view)")
        if demo and isinstance(camera, ViewModel):
            image, ground = marks_image, marks_ground
            points = "its four orange marks"
        else:
            image, ground = camera_points(camera)
            kind = "view rectangle's corners" if isinstance(camera, ViewModel) else "camera block"
            points = f"the {kind} from {args.config}"
        if isinstance(camera, HomographyModel) and demo:
            notes.append("a real camera's points over the simulator's view: give --photo to check them")
    return Job(photo=photo, source=f"{what}, {points}", image=image, ground=ground, notes=tuple(notes))


def main(job: Job, out: Path, grid_m: float, save: Path | None = None) -> str:
    """Check ``job``'s points, write the picture to ``out`` (and the model file to ``save``); returns what to print.

    Raises:
        PointsError: the points are not a camera looking at the ground ahead of the blade.
        OSError: the picture cannot be written.
    """
    import cv2

    from services.tools.calibrate.geometry import GRID, calibration
    from services.tools.calibrate.picture import draw_calibration
    from services.tools.calibrate.points import check_points
    from services.tools.calibrate.report import model_file, report

    image, ground = np.round(job.image, 6), np.round(job.ground, 4)  # what the block prints, checked as such
    check_points(image, ground)
    cal = calibration(image, ground, GRID, frame_size=(job.photo.shape[1], job.photo.shape[0]))
    notes = list(job.notes)
    share = abs(cv2.contourArea(image.astype(np.float32)))
    if share < 0.1:
        notes.append(f"the four points span {share:.0%} of the image: marks spread wider over the view give a steadier calibration")
    fp = cal.footprint
    caption = [
        f"biomow calibrate: {job.source}",
        f"left: the photo; right: the photo laid on the ground, forward up. Yellow: forward, cyan: right, every "
        f"{grid_m * 100:g} cm (m from the blade centre); white: the {GRID[0]} x {GRID[1]} rarity cells; magenta: the four points.",
        f"view {fp.near_m:.2f} to {fp.far_m:.2f} m ahead, {fp.near_width_m:.2f} m wide near, {fp.far_width_m:.2f} m far",
    ]
    picture = draw_calibration(job.photo, cal, grid_m, caption)
    if not cv2.imwrite(str(out), picture):
        raise OSError(f"cannot write {out}: OpenCV could not write it")
    if save is not None:
        try:
            save.write_text(model_file(cal, job.source))
        except OSError as exc:
            raise OSError(f"cannot write {save}: {exc.strerror or exc}") from None
        notes.append(f"wrote the camera model to {save}: set model_file = \"{save}\" in the camera's settings")
    return report(cal, job.source, str(out), notes)


def cli(argv: list[str] | None = None) -> int:
    args = parse_args(argv)

    def check() -> tuple[Job, Path, Path | None]:
        out = output_file(args.out, (".png", ".jpg", ".jpeg"))
        save = None if args.save is None else output_file(args.save, (".toml",), "--save")
        return plan(args), out, save

    def run(checked: tuple[Job, Path, Path | None], _stop: object) -> None:
        job, out, save = checked
        print(main(job, out, args.grid_cm / 100, save))

    # UsageError, PointsError, ConfigError (ValueError) and a file it cannot write (OSError): exit 2, one line
    return run_tool("calibrate", check, run, refused=(ValueError, OSError), log_level=None, stop_signals=False)


if __name__ == "__main__":
    exit_now(cli())
