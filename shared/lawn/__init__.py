"""Lawn simulator, pure core: a virtual lawn with ground truth, a random mower,
the camera's view ahead of the blades, cutting, metrics and the session map, and the lawn's
dynamics between sessions (growth, cut survival, flowering, seed, meadow, gaps) for a season.

No zenoh and no services here; the camera service's ``sim`` source and ``biomow demo`` wire it
up. A session, in short::

    lawn = Lawn.generate(LawnSettings())
    robot = Robot(RobotSettings(), lawn.width_m, lawn.height_m)
    for _ in range(n):
        pose = robot.step(0.1)
        frame = render_view(lawn, pose)            # → camera/frame
        cut_along(lawn, robot.last_waypoints, 0.2, blade_on)
    save_map(lawn, poses, blade_flags, "map.png")

and a season, session after session (``shared.lawn.dynamics``)::

    rng = np.random.default_rng(seed)
    for week in range(weeks):
        ...                                         # a session, as above
        week_metrics = season_metrics(lawn)         # richness, shannon, mown_share, jungle_share, ...
        advance(lawn, 7, rng)                       # the cuts take effect, the lawn grows a week

See docs/lawn-simulator.md and docs/season.md.
"""

from shared.lawn.camera_view import camera_model, render_view, view_corners, view_footprint, view_truth
from shared.lawn.cutting import blade_footprint, blade_sweep, cut_along
from shared.lawn.exposure import SimCamera
from shared.lawn.dynamics import (
    GrowthReport,
    advance,
    apply_cuts,
    flower,
    green_over,
    grow,
    open_ground,
    set_seed,
    shade_out,
)
from shared.lawn.lawn import CellState, CutReport, Lawn
from shared.lawn.life import LIFE_FORMS, KindTable, LawnLife
from shared.lawn.optics import OpticsSettings
from shared.lawn.looks import LawnLooks, repaint, sow
from shared.lawn.metrics import LawnMetrics, compute_metrics, format_metrics, format_run_over, path_length, protected_run_over
from shared.lawn.objects import LawnObject, ObjectLayer
from shared.lawn.photos import PhotoError, find_photos
from shared.lawn.plants import PLANT_KINDS, PlantKind
from shared.lawn.robot import Pose, Robot
from shared.lawn.season_metrics import SeasonMetrics, season_metrics, shannon_index
from shared.lawn.settings import (
    DEFAULT_MIX,
    DEFAULT_TRAITS,
    DynamicsSettings,
    GrassSettings,
    KindTraits,
    LawnSettings,
    LifeForm,
    PlantSettings,
    RobotSettings,
    SimSettings,
    SimSourceSettings,
    ViewSettings,
)
from shared.lawn.variety import OBJECT_KINDS, VarietySettings


def __getattr__(name: str):
    # matplotlib is imported only by whoever draws the map, not by the camera service.
    if name == "save_map":
        from shared.lawn.mapplot import save_map

        return save_map
    raise AttributeError(f"module 'shared.lawn' has no attribute {name!r}")


__all__ = [
    "DEFAULT_MIX",
    "DEFAULT_TRAITS",
    "LIFE_FORMS",
    "OBJECT_KINDS",
    "PLANT_KINDS",
    "CellState",
    "CutReport",
    "DynamicsSettings",
    "GrassSettings",
    "GrowthReport",
    "KindTable",
    "KindTraits",
    "Lawn",
    "LawnLife",
    "LawnLooks",
    "LawnMetrics",
    "LawnObject",
    "LawnSettings",
    "LifeForm",
    "ObjectLayer",
    "PhotoError",
    "OpticsSettings",
    "PlantKind",
    "PlantSettings",
    "Pose",
    "Robot",
    "RobotSettings",
    "SeasonMetrics",
    "SimCamera",
    "SimSettings",
    "SimSourceSettings",
    "VarietySettings",
    "ViewSettings",
    "advance",
    "apply_cuts",
    "blade_footprint",
    "blade_sweep",
    "camera_model",
    "compute_metrics",
    "cut_along",
    "find_photos",
    "flower",
    "format_metrics",
    "format_run_over",
    "green_over",
    "grow",
    "open_ground",
    "path_length",
    "protected_run_over",
    "render_view",
    "repaint",
    "save_map",
    "season_metrics",
    "set_seed",
    "shade_out",
    "shannon_index",
    "sow",
    "view_corners",
    "view_footprint",
    "view_truth",
]
