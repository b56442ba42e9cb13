"""Which tests are ``unit`` and which ``integration``: one table, applied by conftest.py.

- integration: the test opens a real Zenoh session or a loopback server (the VLM HTTP boundary), starts a
  process (subprocess or multiprocessing), or drives the MuJoCo world through an episode (the arm moving
  under control or a ground-truth oracle, perception over the simulator's frames, a benchmark run).
- unit: everything else, in this process with no network session: maths, models, configs, parsing,
  documentation checks, and MuJoCo models loaded to check geometry, kinematics or one rendered frame.

``pytest -m unit`` is the quick loop (well under a minute here); ``-m integration`` the rest. A module is
classified whole in ``MODULES``; a test of the other kind in it is named in ``TESTS``. A test's own
``@pytest.mark.unit`` / ``@pytest.mark.integration`` (or a module's ``pytestmark``) wins over both.
tests/test_habits.py fails on a test module missing here, so a new file is classified when it lands.
"""

from __future__ import annotations

from typing import Literal

Kind = Literal["unit", "integration"]

MODULES: dict[str, Kind] = {
    "test_habits.py": "unit",
    "test_install_roles.py": "unit",
    "test_no_task_constants.py": "unit",
    "bench/test_bench_control.py": "integration",
    "bench/test_bench_faults.py": "integration",
    "bench/test_bench_faults_spoof.py": "integration",
    "bench/test_bench_faults_partition.py": "unit",
    "bench/test_bench_fleet.py": "integration",
    "bench/test_bench_record.py": "integration",
    "bench/test_bench_imports.py": "unit",
    "bench/test_bench_prompts.py": "unit",
    "bench/test_bench_sim.py": "integration",
    "bench/test_bench_spatial.py": "integration",
    "bench/test_bench_tasks.py": "integration",
    "bench/test_bench_transport.py": "integration",
    "cloud/test_cloud_answer_schema.py": "unit",
    "cloud/test_cloud_decompose.py": "unit",
    "cloud/test_cloud_hostile.py": "unit",
    "cloud/test_cloud_limits_refusals.py": "unit",
    "cloud/test_cloud_litellm.py": "integration",
    "cloud/test_cloud_memory.py": "unit",
    "cloud/test_cloud_node.py": "integration",
    "cloud/test_cloud_fleet.py": "integration",
    "cloud/test_cloud_fleet_netns.py": "integration",
    "cloud/test_cloud_offline_depth.py": "unit",
    "cloud/test_cloud_fleet_processes.py": "integration",
    "cloud/test_fleet_share.py": "unit",
    "cloud/test_cloud_offline_keyed.py": "unit",
    "cloud/test_cloud_offline_survey.py": "unit",
    "cloud/test_cloud_parsing.py": "unit",
    "cloud/test_cloud_plan_ledger.py": "unit",
    "cloud/test_cloud_planner.py": "unit",
    "cloud/test_cloud_prompts.py": "unit",
    "cloud/test_cloud_recovery.py": "integration",
    "cloud/test_cloud_topology.py": "unit",
    "cloud/test_cloud_trust.py": "integration",
    "cloud/test_cloud_vlm.py": "unit",
    "common/test_bus_loopback.py": "integration",
    "view/test_view_browser.py": "integration",
    "view/test_view_live.py": "integration",
    "view/test_ros_mirror.py": "integration",
    "view/test_view_units.py": "unit",
    "common/test_bus_shm.py": "integration",
    "common/test_cli.py": "unit",
    "common/test_codec.py": "unit",
    "common/test_compiled.py": "unit",
    "common/test_config.py": "unit",
    "common/test_docs.py": "unit",
    "common/test_epochs.py": "integration",
    "common/test_geometry.py": "unit",
    "common/test_import_cycles.py": "unit",
    "common/test_jsonview.py": "unit",
    "common/test_limits.py": "unit",
    "common/test_mtls_acl.py": "integration",
    "common/test_netns_router.py": "integration",
    "common/test_recorder.py": "integration",
    "common/test_recording.py": "unit",
    "common/test_recording_json.py": "unit",
    "common/test_sender.py": "integration",
    "common/test_streams.py": "unit",
    "edge/control/test_control_config.py": "unit",
    "edge/control/test_control_executor.py": "integration",
    "edge/control/test_control_fine.py": "unit",
    "edge/control/test_control_franky_robot.py": "integration",
    "edge/control/test_control_kinematics.py": "unit",
    "edge/control/test_control_limits.py": "unit",
    "edge/control/test_control_motion.py": "unit",
    "edge/control/test_control_package.py": "unit",
    "edge/control/test_control_perception_e2e.py": "integration",
    "edge/control/test_control_safety.py": "unit",
    "edge/control/test_control_server.py": "integration",
    "edge/control/test_control_targets.py": "unit",
    "edge/devices/test_devices_realsense.py": "unit",
    "edge/spatial/test_spatial_config.py": "unit",
    "edge/spatial/test_spatial_ellipsoid.py": "unit",
    "edge/spatial/test_spatial_envelopes.py": "unit",
    "edge/spatial/test_spatial_jit.py": "unit",
    "edge/spatial/test_spatial_labeler.py": "unit",
    "edge/spatial/test_spatial_labeling.py": "unit",
    "edge/spatial/test_spatial_network.py": "unit",
    "edge/spatial/test_spatial_masks.py": "unit",
    "edge/spatial/test_spatial_partition.py": "unit",
    "edge/spatial/test_spatial_pipeline.py": "unit",
    "edge/spatial/test_spatial_projection.py": "unit",
    "edge/spatial/test_spatial_registration.py": "unit",
    "edge/spatial/test_spatial_registration_kernels.py": "unit",
    "edge/spatial/test_spatial_rib.py": "unit",
    "edge/spatial/test_spatial_scene_graph.py": "unit",
    "edge/spatial/test_spatial_segments.py": "unit",
    "edge/spatial/test_spatial_sim.py": "integration",
    "edge/spatial/test_spatial_support.py": "unit",
    "edge/spatial/test_spatial_view_union.py": "unit",
    "edge/spatial/test_spatial_visibility.py": "unit",
    "edge/spatial/test_spatial_warmup.py": "unit",
    "edge/test_edge_node.py": "integration",
    "edge/test_edge_trust.py": "integration",
    "sim/test_sim_camera.py": "unit",
    "sim/test_sim_cli.py": "unit",
    "sim/test_sim_fleet.py": "integration",
    "sim/test_sim_config.py": "unit",
    "sim/test_sim_depth_noise.py": "unit",
    "sim/test_sim_edge_only_vlm.py": "unit",
    "sim/test_sim_episode.py": "unit",
    "sim/test_sim_episodes_slow.py": "integration",
    "sim/test_sim_faults.py": "unit",
    "sim/test_sim_family.py": "unit",
    "sim/test_sim_kinematics_match.py": "unit",
    "sim/test_sim_launch.py": "integration",
    "sim/test_sim_metrics.py": "unit",
    "sim/test_sim_local_llm.py": "integration",
    "sim/test_sim_oracle.py": "integration",
    "sim/test_sim_robot.py": "unit",
    "sim/test_sim_scene_camera.py": "integration",
    "sim/test_sim_sensing_faults.py": "unit",
    "sim/test_sim_scoring.py": "unit",
    "sim/test_sim_transforms.py": "unit",
    "sim/test_sim_world.py": "unit",
}
"""Module path under tests/ -> the kind of its tests."""

TESTS: dict[str, Kind] = {
    "test_habits.py::test_every_test_is_exactly_one_of_unit_or_integration": "integration",
    "bench/test_bench_imports.py::test_every_bench_verb_imports_and_shows_its_options": "integration",
    "bench/test_bench_tasks.py::test_wilson_interval": "unit",
    "bench/test_bench_fleet.py::test_bench_fleet_refuses_a_robot_count_that_is_not_positive": "unit",
    "cloud/test_cloud_node.py::test_cli_switches_map_to_the_planner_config": "unit",
    "sim/test_sim_fleet.py::test_a_fleet_refuses_cloud_ablations_and_several_episodes": "unit",
    "cloud/test_cloud_vlm.py::test_offline_path_imports_no_edge_sim_or_litellm": "integration",
    "test_install_roles.py::test_the_cloud_process_imports_no_edge_or_sim_library": "integration",
    "test_install_roles.py::test_the_edge_process_imports_no_cloud_or_sim_library": "integration",
    "common/test_streams.py::test_writers_need_every_parameter_and_no_wildcard_and_queries_their_schema": "integration",
    "common/test_streams.py::test_a_reader_without_parameters_hears_every_value_and_a_late_joiner_gets_the_cache":
        "integration",
}
"""``module::test`` (the function's name, without parameters) -> its kind, where it differs from its module's."""


def kind_of(module: str, test: str) -> Kind | None:
    """The table's kind for ``test`` in ``module`` (a path under tests/), or None if the module is not listed."""
    return TESTS.get(f"{module}::{test}", MODULES.get(module))
