"""Shared test helpers and the suite's tiers.

Helpers (``from conftest import uav, one_error_line, free_udp_port, children_of``): the ``uavtraffic``
command as a subprocess, the bad-input contract's one-line check, free loopback ports, a
process's children.
The SITL's port layout helpers (free_base, Sitl, sitl) stay in test_sitl_util.

Tiers: tests that take more than about 10 s on a busy 2-core machine are marked ``slow``
(``python -m pytest -m "not slow" -n 4 --dist loadfile`` is the fast tier); tests that start
SITL processes and companions over loopback are marked ``loop``.  The marks are listed here,
by file and test name (MARKS), so that they are in one place; a name listed for a collected
file that matches no test is an error (a renamed test would otherwise silently leave its tier).
"""
from __future__ import annotations

import os
import socket
import subprocess
import sys
from pathlib import Path
from typing import Mapping

import pytest

UAV = [sys.executable, "-m", "uavtraffic"]


def uav(*argv: str, timeout: float = 300,
        env: Mapping[str, str] | None = None) -> subprocess.CompletedProcess:
    """``uavtraffic ARGV…`` in a fresh process, its output captured as text."""
    return subprocess.run(UAV + list(argv), capture_output=True, text=True, timeout=timeout,
                          env=env)


def one_error_line(r: subprocess.CompletedProcess) -> str:
    """The bad-input contract: exactly one non-empty line on stderr, no traceback; returns it."""
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    return lines[0]


def children_of(pid: int, needle: str = "") -> list[int]:
    """The live child processes of ``pid`` whose command line contains ``needle``."""
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            continue
        if int(stat.rsplit(")", 1)[1].split()[1]) == pid and needle in cmd:
            out.append(int(d.name))
    return out


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def free_tcp_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


ALL = "*"
# marker -> file -> the test names (without parameters) it marks; ALL marks the whole file
MARKS: dict[str, dict[str, set[str]]] = {
    "slow": {     # measured ≥ 10 s (call) in a whole-suite run on the shared 2-core machine
        "test_evolve.py": {
            "test_a_dying_worker_is_replaced_and_the_result_is_unchanged",
            "test_bad_input_is_one_line_exit_2[args3-cannot reach the Dask scheduler]",
            "test_converge_limit_goes_on_past_the_budget_until_the_median_f_converges",
            "test_dask_local_cluster_gives_the_same_evolution",
            "test_interrupted_before_the_first_checkpoint_does_not_promise_a_resume",
            "test_killed_run_resumes_to_the_uninterrupted_result",
            "test_resume_continues_bit_for_bit",
            "test_resume_refuses_other_configurations_and_corrupt_checkpoints",
            "test_workers_2_gives_the_same_evolution",
            "test_workers_exit_when_the_evolution_is_killed",
        },
        "test_compile_once.py": {ALL},
        "test_constrained.py": {"test_constrained_resume_continues_bit_for_bit"},
        "test_fastpath.py": {"test_removing_delay_lowers_collisions_and_raises_v_eff"},
        "test_front.py": {"test_one_constrained_evolution_per_cap", "test_front_of_every_candidate_flown"},
        "test_r_target.py": {"test_evolution_records_it_in_set_and_provenance_and_resume_keeps_it"},
        "test_live.py": {
            "test_a_stalled_viewer_does_not_stall_the_sim",
            "test_replay_foxglove_serves_a_recorded_log",
            "test_run_live_streams_while_it_flies_and_results_do_not_change",
            "test_sim_live_advertises_the_log_channels_and_streams_decodable_messages",
        },
        "test_identity_past_255.py": {"test_run_flies_260_vehicles_in_lockstep"},
        "test_physics_equivalence.py": {"test_renumbering_large_fleets_changes_no_statistic"},
        "test_live_decimation.py": {"test_live_view_of_1000_vehicles_stays_under_its_byte_rate"},
        "test_logs_plot.py": {"test_plot_cli_png_and_gif"},
        "test_mvp.py": {"test_mvp_is_validated_like_cv_and_fifo"},
        "test_plugin_example.py": {
            "test_example_evolves_one_generation",
            "test_example_flies_over_mavlink_in_lockstep",
            "test_module_name_plugin_evolves_scans_and_validates",
            "test_sim_by_entry_point_equals_sim_by_module_name",
        },
        "test_plugins.py": {
            "test_fast_path_failure_ends_the_run_names_the_agent_and_keeps_the_log",
            "test_listing_reports_a_broken_plugin_and_the_rest_still_work",
            "test_mavlink_run_ends_when_a_companion_controller_fails",
        },
        "test_readme_snippet.py": {
            "test_readme_mavsdk_snippet_flies_takes_off_first_and_lands",
            "test_readme_snippets_say_no_autopilot_found_without_a_sitl",
            "test_readme_pymavlink_snippet_flies_ardupilot_guided_and_lands",
        },
        "test_run_agreement.py": {"test_lockstep_mavlink_agrees_with_fast_path"},
        "test_runspec.py": {"test_sitl_and_companions_fly_the_same_from_config_as_from_flags"},
        "test_run_job.py": {
            "test_companion_failing_setup_ends_run_instead_of_hanging",
            "test_ctrl_c_stops_everything",
            "test_injected_companion_fault_continues",
            "test_killed_companion_fails_safe_and_is_reported",
            "test_killed_sitl_ends_run_with_clear_message_and_keeps_log",
            "test_lockstep_run_is_deterministic",
            "test_run_ardupilot_flavour",
            "test_run_small_fleet_reports_metrics_and_log",
            "test_run_with_signing",
        },
        "test_radio_batch.py": {"test_batched_radio_parsed_by_pymavlink_and_flight_unchanged"},
        "test_run_loop_report.py": {"test_run_json_reports_late_share_cpu_and_radio_packing"},
        "test_run_trajectory.py": {"test_noise_free_lockstep_run_tracks_fast_path"},
        "test_shards.py": {
            "test_a_shard_that_dies_ends_the_world_with_its_stderr_and_the_log_is_kept",
            "test_a_shard_whose_companion_starts_late_holds_the_world_without_failing",
            "test_sharded_lockstep_run_is_the_one_process_run_bit_for_bit",
        },
        "test_sitl_ardupilot.py": {"test_pymavlink_flies_ardupilot_guided_and_timeout_stops_one"},
        "test_sitl_clock.py": {"test_lockstep_deterministic_radio_relayed_unchanged_after_t_del"},
        "test_sitl_faults.py": {
            "test_junk_flood_does_not_stop_the_others",
            "test_nan_and_absurd_setpoints_hold_with_statustext",
        },
        "test_sitl_fuzz.py": {"test_fuzz_every_message_and_command_both_ports"},
        "test_sitl_mavsdk.py": {"test_mavsdk_flies_three_px4_vehicles"},
        "test_sitl_mission.py": {
            "test_mavproxy_wp_load_and_mode_auto_on_the_gcs_port",
            "test_mavsdk_flies_4_waypoint_mission_and_goto_location",
            "test_mavwp_wpl_file_flies_in_ardupilot_auto",
        },
        "test_sitl_rtl.py": {"test_rtl_climbs_to_return_altitude_then_flies_home"},
        "test_sitl_setpoints.py": {
            "test_body_ned_velocity_follows_commanded_yaw_and_position_setpoints",
        },
        "test_study.py": {
            "test_delay_study_rows_beside_the_paper",
            "test_scan_bad_input[args2-cannot reach the Dask scheduler]",
            "test_scan_two_sets_over_densities",
        },
        "test_validate.py": {
            "test_bad_input_is_one_line_and_exit_2[args3-cannot reach the Dask scheduler]",
            "test_default_set_on_the_default_profile_fails_only_on_close_passes",
            "test_validate_end_to_end_with_a_companion_really_lost",
            "test_verdict_identical_with_one_and_two_workers_and_dask",
        },
    },
    "loop": {
        **dict.fromkeys(["test_run_job.py", "test_run_agreement.py", "test_run_errors.py",
                         "test_run_trajectory.py", "test_readme_snippet.py", "test_logs_run.py",
                         "test_radio_batch.py", "test_run_loop_report.py",
                         "test_sitl_ardupilot.py", "test_sitl_clock.py", "test_sitl_faults.py",
                         "test_sitl_fuzz.py", "test_sitl_log.py", "test_sitl_mavsdk.py",
                         "test_sitl_mission.py", "test_sitl_params.py", "test_sitl_safety.py",
                         "test_sitl_setpoints.py", "test_link_parts.py",
                         "test_identity_past_255.py"], {ALL}),
        "test_mvp.py": {"test_mvp_flies_over_mavlink", "test_mvp_is_validated_like_cv_and_fifo"},
        "test_live.py": {"test_run_live_streams_while_it_flies_and_results_do_not_change"},
        "test_plugin_example.py": {"test_example_flies_over_mavlink_in_lockstep",
                                   "test_module_name_plugin_evolves_scans_and_validates"},
        "test_plugins.py": {"test_mavlink_run_ends_when_a_companion_controller_fails"},
        "test_validate.py": {"test_validate_end_to_end_with_a_companion_really_lost"},
        "test_bridge_link.py": {"test_mavsdk_shaped_flight_against_the_sitl"},
        "test_bad_input.py": {"test_run_with_a_port_in_use_exits_2"},
        "test_runspec.py": {"test_sitl_and_companions_fly_the_same_from_config_as_from_flags"},
    },
}


# the per-test timeout is 300 s (pyproject); these measured 90-150 s on a loaded machine or
# wait on subprocesses with 600 s limits of their own
TIMEOUTS_S: dict[str, dict[str, float]] = {
    "test_evolve.py": {ALL: 900},
    "test_fastpath.py": {"test_removing_delay_lowers_collisions_and_raises_v_eff": 900},
    "test_plugin_example.py": {"test_module_name_plugin_evolves_scans_and_validates": 900},
    "test_run_agreement.py": {"test_lockstep_mavlink_agrees_with_fast_path": 900},
    "test_validate.py": {"test_validate_end_to_end_with_a_companion_really_lost": 900},
    "test_study.py": {ALL: 900},
}


# The heaviest files, by their measured wall time in a whole-suite run (seconds, four workers
# on the 2-core machine).  Workers take a file at a time (--dist loadfile), so the suite runs
# these first, longest first: a long file started last would leave the other workers idle
# while it finishes.  A file missing here only runs later; nothing else depends on the list.
FILE_SECONDS = {
    "test_validate.py": 380, "test_evolve.py": 166, "test_bad_input.py": 138,
    "test_run_job.py": 122, "test_shards.py": 120, "test_r_target.py": 115,
    "test_fastpath.py": 98, "test_plugin_example.py": 87, "test_front.py": 87,
    "test_live.py": 83, "test_validate_stats.py": 82, "test_plugins.py": 80,
    "test_physics_equivalence.py": 76, "test_sitl_mission.py": 61,
    "test_readme_snippet.py": 59, "test_sitl_fuzz.py": 52, "test_sitl_faults.py": 52,
    "test_run_agreement.py": 51, "test_new_user.py": 49, "test_constrained.py": 46,
    "test_identity_past_255.py": 46,
}


def pytest_configure(config: pytest.Config) -> None:
    """The suite's compiled tick loops (test plugins' included) live in a directory of their
    own, ``kernels-tests`` beside the product's ``kernels`` in the user's cache, shared by
    every worker and subprocess (xdist starts its workers after this hook, with this
    environment) and kept between runs: no test compiles a loop another already compiled,
    and test plugins stay out of the product's cache.  $UAVTRAFFIC_KERNEL_DIR, when set, wins.
    xdist's own order of files (by their number of tests, xdist >= 3.8) is switched off,
    even if asked for, so that FILE_SECONDS decides."""
    if not hasattr(config, "workerinput"):
        cache = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache"))
        os.environ.setdefault("UAVTRAFFIC_KERNEL_DIR", str(cache / "uavtraffic" / "kernels-tests"))
    if hasattr(config.option, "loadscopereorder"):
        config.option.loadscopereorder = False


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    items.sort(key=lambda item: -FILE_SECONDS.get(item.path.name, 0))   # stable within a file
    files = {}
    for item in items:
        files.setdefault(item.path.name, item.path)
        name = getattr(item, "originalname", item.name)
        for marker, table in MARKS.items():
            wanted = table.get(item.path.name, set())
            if ALL in wanted or name in wanted or item.name in wanted:   # item.name: one case
                item.add_marker(getattr(pytest.mark, marker))
        timeout = TIMEOUTS_S.get(item.path.name, {})
        if name in timeout or ALL in timeout:
            item.add_marker(pytest.mark.timeout(timeout.get(name, timeout.get(ALL))))
    # a case named with its parametrize id must be one pytest collected (an id that shifted
    # would silently drop the case from its tier), unless the command line picked single tests
    cases = {item.name for item in items}
    whole_files = not any("::" in arg for arg in config.args)
    source = {file: path.read_text() for file, path in files.items()}     # each file once
    stale = [f"{marker}: {file}::{name}" for marker, table in [*MARKS.items(), ("timeout", TIMEOUTS_S)]
             for file in files for name in set(table.get(file, ())) - {ALL}
             if f"def {name.split('[')[0]}(" not in source[file]
             or ("[" in name and whole_files and name not in cases)]
    if stale:
        raise pytest.UsageError(f"conftest.MARKS names tests that do not exist: {', '.join(stale)}")
