"""Where each command of the docs and ``--help`` is run: the registry tests/test_docs_commands.py checks (docs/layout.md).

Keys are command *forms* (:func:`tests.docs_commands.form_of`: program, sub-command, sorted flags,
each ``--set`` key). A form lives in exactly one of the three tables; a doc or help command whose
form is in none fails the test, and so does an entry no command uses any more. Commands in a
block marked ``hardware``, usage synopses (``[--flag X]``) and a command's bare name in a ``--help`` need no
entry: they are only parsed; a service's ``--help`` example (``e.g. --set K=V``) is run with --print-config.
"""

from __future__ import annotations

#: Forms the doc test runs itself, as written (paths under a temporary folder): the exit code each must give.
RUN_HERE: dict[str, int] = {
    "biomow --version": 0,
    "biomow camera --print-config": 0,
    "biomow demo --out --patrol": 2,  # first-hour: a patrol too short for τ, refused before anything starts
    "biomow evaluate --frames --out --patrol --set=density.tau.shar": 2,  # first-hour: a misspelt key
    "biomow evaluate --config --frames --out --patrol": 2,  # first-hour: the embedder's file given as the density's
    "biomow certs init --robot": 0,
    "biomow certs issue --dir --robot --role": 0,
    "biomow certs issue --dir --replace --role": 0,
    "biomow certs issue --dir --host --replace --robot --role": 0,
    "biomow certs issue --dir --host --robot --role": 0,
}

#: Forms another test runs (as written, or with short settings and files of its own): form → node id.
BY_TEST: dict[str, str] = {
    "biomow router": "tests/test_launcher.py::test_a_started_router_listens_where_the_group_says_and_stops_cleanly",
    "biomow router --credentials": "tests/test_router.py::test_a_secure_router_counts_what_it_refuses_and_says_who",
    "biomow router --credentials --listen": "tests/test_secure_bus.py::test_fleet_depot_sees_every_robot_and_no_robot_writes_another",
    "biomow router --credentials --identity --listen": "tests/test_secure_bus.py::test_fleet_depot_sees_every_robot_and_no_robot_writes_another",
    "biomow router --connect --credentials --set=robot_id": "tests/test_secure_bus.py::test_fleet_depot_sees_every_robot_and_no_robot_writes_another",
    "biomow camera": "tests/test_camera_service.py::test_camera_process_publishes_frames_in_order_with_decodable_jpegs",
    "biomow camera --config --set=source.path": "tests/test_camera_service.py::test_corrupt_image_in_folder_is_counted_and_the_loop_goes_on",
    "biomow embedder": "tests/test_supervised.py::test_sigkill_each_service_under_supervision",
    "biomow density": "tests/test_density_service.py::test_sigkill_mid_mowing_resumes_with_the_same_bank_tau_and_decisions",
    "biomow actuator": "tests/test_actuator_service.py::test_sigterm_on_actuator_process_leaves_relay_off",
    "biomow recorder": "tests/test_recorder.py::test_sigterm_closes_the_file_with_its_summary",
    "biomow up": "tests/test_supervised.py::test_sigkill_each_service_under_supervision",
    "biomow tap": "tests/test_tap.py::test_tap_prints_messages_from_the_bus",
    "biomow tap --hz": "tests/test_tap.py::test_tap_hz_prints_a_rate_line_per_key",
    "biomow tap --credentials": "tests/test_secure_bus_deploy.py::test_tap_watches_a_secure_bus_as_the_observer_and_shows_refusals",
    "biomow web --credentials": "tests/test_web_access.py::test_secure_bus_a_local_user_and_a_rebinding_page_cannot_use_the_operators_page",
    "biomow foxglove": "tests/test_foxglove.py::test_biomow_foxglove_serves_frames_poses_and_decisions_live",
    "biomow foxglove --allow-origin": "tests/test_foxglove.py::test_biomow_foxglove_serves_frames_poses_and_decisions_live",
    "biomow foxglove --credentials": "tests/test_foxglove.py::test_bridge_watches_a_secure_bus_as_the_observer",
    "biomow foxglove --expose --host": "tests/test_foxglove.py::test_expose_allows_a_network_host_and_help_says_there_is_no_authentication",
    "biomow bridge openmower --homeassistant": "tests/test_bridge.py::test_home_assistant_discovers_the_robot_and_its_controls_reach_density",
    "biomow demo --mow --out": "tests/test_demo.py::test_short_demo_writes_map_metrics_and_recording",
    "biomow record info": "tests/test_replay.py::test_record_info_summarises_a_complete_and_a_cut_file",
    "biomow record export": "tests/test_foxglove_export.py::test_cli_export_writes_and_reports",
    "biomow replay": "tests/test_replay.py::test_biomow_replay_command_republishes_a_killed_recorders_file",
    "biomow replay --keys --speed": "tests/test_replay.py::test_replay_keeps_the_recorded_timing_scaled_by_speed",
    "biomow replay --keys --restamp": "tests/test_replay.py::test_replay_onto_another_robot_with_keys_and_restamp",
    "biomow replay --robot-id": "tests/test_replay.py::test_replay_onto_another_robot_with_keys_and_restamp",
    "biomow replay --credentials": "tests/test_replay_secure.py::test_biomow_replay_joins_the_secure_bus_with_credentials",
    "biomow map --out": "tests/test_tool_outputs.py::test_map_out_without_a_suffix_writes_and_says_the_png",
    "biomow calibrate --demo --out": "tests/test_calibrate.py::test_the_demo_calibrates_the_sims_own_view",
    "biomow calibrate --ground-points --image-points --out --photo --pixels --save": "tests/test_calibrate.py::test_pixels_are_taken_relative_to_the_photo",
    "biomow calibrate --ground-points --image-points --out --photo --save": "tests/test_camera_model.py::test_a_real_cameras_model_comes_from_the_file_biomow_calibrate_saves",
    "biomow embed --out": "tests/test_offline_tools.py::test_embed_writes_npz_and_caches",
    "biomow analyze --out": "tests/test_analyze.py::test_csv_and_markdown_tables_have_one_row_per_dataset",
    "biomow analyze --out --scores": "tests/test_analyze.py::test_scores_give_a_spearman_correlation",
    "biomow evaluate --frames --out --patrol": "tests/test_evaluate_modes.py::test_evaluate_default_is_the_frozen_patrol_bank",
    "biomow evaluate --frames --out --patrol --sequential": "tests/test_evaluate_modes.py::test_evaluate_sequential_mows_the_rare_patch_it_keeps_seeing",
    "biomow evaluate --frames --out --patrol --set=density.tau.share": "tests/test_offline_tools.py::test_evaluate_spares_the_flowery_frames",
    "biomow evaluate --set=density.k": "tests/test_offline_tools.py::test_evaluate_spares_the_flowery_frames",
    "biomow season --out --weeks": "tests/test_season.py::test_a_tiny_season_end_to_end_writes_every_file_and_repeats_for_a_seed",
    "biomow season --config --out --weeks": "tests/test_season.py::test_a_tiny_season_end_to_end_writes_every_file_and_repeats_for_a_seed",
    "biomow season --out --strategies --weeks": "tests/test_season.py::test_strategies_pick_a_subset_in_their_order",
    "biomow season --camera --lawn --out --photos --strategies --weeks": "tests/test_season.py::test_a_season_on_a_lawn_composed_from_photos",
    "biomow season --out --seed --strategies --weeks": "tests/test_season.py::test_strategies_pick_a_subset_in_their_order",
}

#: Forms no test runs, and why; each is still parsed (a ``biomow`` command) or checked (a script's file and flags).
NOT_RUN: dict[str, str] = {
    "./dev": "the developer script: ./dev setup makes the .venv this suite runs in, ./dev test runs the suite, "
             "./dev demo is biomow demo --out out/demo (its short run: tests/test_demo.py)",
    ".": "the shell's own: activates the .venv",
    "echo": "the shell's own: prints the exit code of the line before",
    "chown": "root on the robot: gives the credentials to the biomow group",
    "sudo": "root on the robot: installing the units, users, folders and the recordings' disk (docs/robot-guide.md)",
    "git": "cloning this repository onto the robot",
    "ssh": "a tunnel from a laptop to the robot",
    "python -": "first-hour's lawn folders (9 s): the test compiles it and imports its names; bench/docs_samples.py runs it",
    "python bench/photo_lawn.py": "rebuilds the real photos from repository snapshots under /work/.mirror (bench/real_photos_sources.py), which a test machine may not have",
    "python bench/density.py": "a benchmark (minutes): run by hand, its results written up in docs/bench-density.md",
    "python bench/lawn_variety.py --seed": "a benchmark (a minute a lawn): run by hand, written up in docs/lawn-simulator.md",
    "biomow demo --camera --lawn --out": "a whole demo on the real lawn seen from above (3 minutes); tests/test_variety_runs.py "
        "checks that --lawn and --camera reach the camera's settings and that the summary counts the passes",
    "python bench/sim_hardness.py --photos": "a benchmark (5 minutes): the simulator's cameras and lawns against the real "
                                             "photos, written up in docs/lawn-simulator.md",
    "python bench/sim_hardness.py --cost": "a benchmark (a minute): the sim camera's render cost per frame",
    "python bench/density.py --full": "a benchmark (about 20 minutes)",
    "python bench/density.py --alpha --full --only --sizes": "a benchmark (minutes)",
    "python bench/density.py --embeddings --only": "a benchmark on a user's own embeddings",
    "python bench/odometry.py --cameras --failures --frames --json --looks --methods --seeds --variety":
        "a benchmark (about 10 minutes): visual odometry against the simulator's true pose, written up in docs/odometry.md",
    "python bench/odometry.py --cameras --failures --frames --json --looks --methods --variety":
        "a benchmark (about 10 minutes): the registration methods side by side (docs/odometry.md)",
    "python bench/odometry.py --cost --json --methods": "a benchmark (about 2 minutes): CPU a frame beside a JPEG baseline",
    "python bench/odometry.py --tables": "prints the JSON of a run of the benchmark above (out/odometry/, not committed) as tables",
    "biomow embed --set=backbone.type --set=backbone.weights": "needs the user's Pl@ntNet-300K weights file (ARCHITECTURE §5); "
        "tests/test_backbones.py loads a checkpoint of its shape, tests/test_checks_first.py the refusal without one",
    "biomow analyze --set=backbone.type --set=backbone.weights": "needs the user's Pl@ntNet-300K weights file, as biomow embed's",
}
