"""The ``view-deviation`` τ rule (issue 31): z in the lawn's view-to-view deviations of each view's rarest cells."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.tools.demo.options import DemoOptions, parse_options
from services.tools.demo.plan import service_overrides
from shared.density.rules import tau_from_rule, view_statistic
from shared.density.settings import GrassDeviationRule, PatchSettings, ViewDeviationRule
from tests.test_patch_memory import grass, patrolled, with_flower


def test_a_view_is_judged_by_its_min_cells_th_rarest_cell():
    maps = np.exp(np.array([[[0.0, -1.0], [-3.0, 2.0]], [[5.0, 4.0], [3.0, 6.0]]]))  # (2 views, 2 × 2 cells)
    assert view_statistic(maps, 1) == pytest.approx([-3.0, 3.0])
    assert view_statistic(maps, 2) == pytest.approx([-1.0, 4.0])
    assert view_statistic(maps, 99) == pytest.approx([2.0, 6.0])  # clipped to the cells a view has
    assert view_statistic(np.exp([1.0, 2.0]), 2) == pytest.approx([1.0, 2.0])  # one ρ per view: the view's own


def test_tau_is_the_views_median_z_deviations_down_read_on_the_grass_side():
    # 9 grass views whose 2nd-rarest cell is 0, ±0.5, ±1, … and one plant view far below
    second = np.array([-2.0, -1.0, -0.5, 0.0, 0.0, 0.5, 1.0, 1.5, 2.0, -40.0])
    maps = np.exp(np.stack([np.array([s - 1.0, s, s + 3.0, s + 4.0]) for s in second]))  # (10 views, 4 cells)
    median = float(np.median(second))
    spread = 1.4826 * float(np.median(second[second >= median] - median))
    tau = tau_from_rule(ViewDeviationRule(z=1.5), maps, min_cells=2)
    assert tau == pytest.approx(math.exp(median - 1.5 * spread))
    # the plant view far below moves neither the median much nor the spread (read above it)
    assert tau_from_rule(ViewDeviationRule(z=1.5), maps[:9], min_cells=2) == pytest.approx(tau, rel=0.35)
    # on one ρ per view it is grass-deviation
    rho = np.exp(second)
    assert tau_from_rule(ViewDeviationRule(z=2.0), rho) == pytest.approx(tau_from_rule(GrassDeviationRule(z=2.0), rho))


def test_with_plants_in_the_patrol_the_rule_spares_a_flower_and_mows_the_grass():
    settings = PatchSettings(memory=800, tau=ViewDeviationRule(z=1.5))
    memory = patrolled(settings, views=50, flowers_every=10)  # 10 % plant views, as a patrol has
    rng = np.random.default_rng(21)
    flowers = [memory.judge(with_flower(rng, at=(r, c))).action for r, c in [(2, 2), (8, 3), (5, 9), (9, 9), (1, 10)]]
    lawn = [memory.judge(grass(rng)).action for _ in range(40)]
    assert flowers.count("spare") == 5
    assert lawn.count("mow") >= 36  # z = 1.5 view deviations down: a few grass views in twenty may fall below
    # τ is the rule over the calibration maps, by the memory's own min_cells
    clean = patrolled(settings, views=50)
    assert memory.tau == pytest.approx(clean.tau, rel=0.1)  # the patrol's plant views barely move it


def test_the_rule_is_a_setting_and_a_demo_option(tmp_path):
    assert PatchSettings(tau={"rule": "view-deviation", "z": 1.5}).tau == ViewDeviationRule(z=1.5)
    with pytest.raises(ValueError):
        ViewDeviationRule(z=0)
    options = parse_options(["--spot-rule", "view-deviation", "--spot-z", "1.5"])
    assert options.spot_rule == "view-deviation" and options.spot_z == 1.5
    assert DemoOptions().spot_rule is None  # the density's own rule, the one it ships
    overrides = service_overrides(options.model_copy(update={"out": tmp_path}))
    assert any('"rule": "view-deviation", "z": 1.5' in arg for arg in overrides["density"])


@pytest.mark.parametrize("argv, tau", [
    ([], None),  # the density's own: what biomow up ships
    (["--spot-share", "0.15"], {"rule": "spare-share", "share": 0.15}),  # as before issue 31
    (["--spot-z", "3"], PatchSettings().tau.model_dump() | {"z": 3.0}),  # the shipped rule at another z
    (["--spot-rule", "grass-deviation"], {"rule": "grass-deviation", "z": 6.0}),
    (["--spot-rule", "capped-deviation", "--spot-share", "0.2"], {"rule": "capped-deviation", "z": 2.0, "share": 0.2}),
], ids=["shipped", "share-alone", "z-alone", "old-rule", "capped-share"])
def test_the_demos_spot_options_name_a_rule_or_leave_the_shipped_one(argv, tau):
    from services.tools.demo.plan import spot_rule

    assert spot_rule(parse_options(argv)) == tau
    if tau is not None:
        PatchSettings(tau=tau)  # a rule the density takes
