"""Every test uses a private installation key, never the user's (``EXOHIL_KEY_FILE``),
and the ``vbus_dir`` fixture gives a test a private exovcan directory.

The ``slow`` marker: ``pytest -m "not slow"`` is the quick loop (a minute or so on 2
cores), ``pytest`` the whole suite. A test is slow when it starts another process
(the exovcan broker, the virtual exoskeleton, a Dask cluster, a VM), or runs long in
process (over about 0.3 s on a loaded 2-core machine). It is marked so by one of:

- its module in :data:`SLOW_MODULES` (cross-process or long throughout);
- a fixture of :data:`SLOW_FIXTURES` (each starts another process);
- its name in :data:`LONG_TESTS` (long in-process tests, measured with
  ``pytest --durations=0``);
- an explicit ``@pytest.mark.slow`` (or a module's ``pytestmark``).

A new test that starts a process through one of those fixtures or modules is slow
without further ado; any other slow test gets the explicit mark.
"""

from __future__ import annotations

import itertools
import os
import re
import shutil
import signal
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from _pytest.mark.expression import Expression

from exo_hil.can import vbus

_KEY_DIR: list[str] = []

#: test modules (or folders) whose tests start processes, a VM or a cluster, or run long
SLOW_MODULES = (
    "e2e/",
    "socketcan/",
    "conformance/",
    "can/test_can_batch.py",
    "can/test_can_ring.py",
    "can/test_can_vbus.py",
    "control/test_envelope_closed_loop.py",
    "firmware/test_process.py",
    "log/test_bench_report_memory.py",
    "log/test_live.py",
    "log/test_truncation.py",
    "profiles/test_cia402_conformance.py",
    "profiles/test_cia402_interop.py",
    "profiles/test_moteus_interop.py",
    "reproduce/test_reproduce_run.py",
    "runtime/test_log_failure.py",
    "runtime/test_peer_failure.py",
    "runtime/test_plots_layout.py",
    "runtime/test_process_holes.py",
    "runtime/test_realtime_phases.py",
    "runtime/test_spawn_handshake.py",
    "runtime/test_transport_results.py",
    "sweep/test_dask.py",
)
#: fixtures that start another process (the exovcan broker, the firmware, a suite run)
#: or run a whole session (``default_log``)
SLOW_FIXTURES = frozenset(
    {"vbus_dir", "firmware", "conformance_run", "socketcan_channel", "default_log"}
)
#: long in-process tests (every parametrization of each), by module::function
LONG_TESTS = frozenset(
    {
        "can/test_can_codec.py::test_a_dbc_is_built_once_per_process",
        "can/test_can_codec.py::test_load_errors",
        "can/test_can_codec.py::test_property_classic_round_trip_and_fast_equals_cantools",
        "can/test_can_codec.py::test_property_classic_typed_encode_edges_equal_cantools",
        "can/test_can_codec.py::test_property_every_message_fast_encode_is_cantools_bit_for_bit",
        "can/test_can_codec.py::test_property_fast_unpack_equals_cantools_on_any_bytes",
        "can/test_can_codec.py::test_property_fd_round_trip_and_fast_equals_cantools",
        "can/test_can_codec.py::test_property_fd_typed_encode_edges_equal_cantools",
        "can/test_can_codec.py::test_property_odd_layouts_equal_cantools",
        "can/test_can_codec.py::test_slow_and_fast_paths_agree_on_samples",
        "can/test_can_columns.py::test_batch_decode_accepts_what_the_codec_accepts",
        "can/test_can_e2e.py::test_cantools_cli_decodes_a_candump_log_of_one_cycle",
        "can/test_can_e2e.py::test_import_exo_hil_can_is_cheap",
        "can/test_can_lint.py::test_a_range_its_bits_cannot_carry",
        "can/test_can_lint.py::test_invalid_fd_size_and_classic_size",
        "can/test_can_lint.py::test_missing_cycle_time_warns",
        "can/test_can_lint.py::test_missing_e2e_duplicate_and_extended_ids",
        "can/test_can_lint.py::test_overlap_and_outside_payload",
        "can/test_can_secoc.py::test_property_accepted_freshness_is_strictly_monotonic",
        "can/test_can_secoc.py::test_protocol_digest_sees_a_swapped_slot",
        "control/test_baselines.py::test_baselines_stay_in_box_and_finite",
        "control/test_baselines.py::test_observer_mfac_tracks_linear_plant",
        "control/test_delay_fastpath.py::test_dead_zone_freeze_decision_is_exact",
        "control/test_delay_fastpath.py::test_default_session_controller_hot_path_is_bit_identical",
        "control/test_delay_fastpath.py::test_delay_hot_path_is_the_general_path_bit_for_bit",
        "control/test_delay_fastpath.py::test_delay_hot_path_long_runs",
        "control/test_delay_fastpath.py::test_info_is_what_last_reports",
        "control/test_delay_fastpath.py::test_scalar_sweep_count_is_algorithm_1s",
        "control/test_delay_fastpath.py::test_switching_paths_mid_run_keeps_the_state",
        "control/test_delay_fastpath.py::test_without_delay_the_box_hot_step_is_the_checked_step_bit_for_bit",
        "control/test_fastpath.py::test_box_fast_path_matches_general_path",
        "control/test_fastpath.py::test_envelope_fast_path_matches_general_path",
        "control/test_fastpath.py::test_hildreth_box_sweeps_is_algorithm_1",
        "control/test_mfacc.py::test_backends_agree_on_paper_problem_in_closed_loop",
        "control/test_mfacc_delay.py::test_delay_compensation_and_dead_zone_stabilise",
        "control/test_mfacc_delay.py::test_ideal_drives_track_closely_with_the_dead_zone",
        "control/test_mfacc_delay.py::test_without_both_fixes_the_loop_degrades",
        "control/test_qp.py::test_backends_agree_on_paper_box_problem",
        "control/test_qp.py::test_piqp_matches_kkt_reference_on_coupled_problems",
        "control/test_rigid_body.py::test_asmc_tracks_three_link_arm_with_perturbed_model",
        "control/test_rigid_body.py::test_fast_regressor_equals_the_textbook_recursion",
        "control/test_rigid_body.py::test_regressor_and_rnea_match_pinocchio",
        "control/test_rigid_body.py::test_regressor_equals_own_rnea",
        "control/test_rigid_body.py::test_regressor_is_linear_in_parameters_and_separates_terms",
        "firmware/test_defects_detectable.py::test_probe_detects_exactly_its_defect",
        "firmware/test_drive_on_sync.py::test_on_sync_equals_sample_latch_status",
        "firmware/test_drive_train.py::test_gear_losses_oppose_motion_and_never_reverse_the_drive",
        "firmware/test_drive_train.py::test_pendulum_period_has_the_reflected_inertia",
        "firmware/test_exoskeleton.py::test_classic_can_profile",
        "firmware/test_exoskeleton.py::test_lockstep_bit_for_bit_repeatable",
        "firmware/test_golden_cycle.py::test_golden_cycle",
        "firmware/test_model.py::test_import_does_not_load_pybullet",
        "firmware/test_model.py::test_paper_trajectories_feasible_with_default_support",
        "firmware/test_sessions.py::test_a_master_of_another_dbc_is_refused",
        "log/test_export_regression.py::test_export_gives_the_frames_the_session_put_on_the_bus",
        "log/test_session_log.py::test_every_channel_is_protobuf_with_its_schema_in_the_file",
        "log/test_session_log.py::test_the_project_channels_read_back_what_the_session_did",
        "log/test_session_log.py::test_the_shipped_layout_is_the_layout_of_example3",
        "log/test_wire.py::test_can_batches_decode_frame_by_frame",
        "log/test_wire.py::test_controller_messages_decode_to_their_fields",
        "log/test_wire.py::test_drives_messages_decode_to_their_fields",
        "log/test_wire.py::test_joint_states_decode_as_foxglove_joint_states",
        "profiles/test_cia402_firmware.py::test_fault_latches_until_a_fault_reset",
        "profiles/test_cia402_firmware.py::test_nmt_stop_is_the_abort_connection_fault",
        "profiles/test_cia402_firmware.py::test_power_state_machine",
        "profiles/test_cia402_firmware.py::test_slew_is_limited_by_the_torque_slope",
        "profiles/test_cia402_firmware.py::test_torque_is_clamped_to_the_max_torque_object",
        "profiles/test_cia402_frames.py::test_inprocess_session_and_its_audit",
        "profiles/test_moteus.py::test_conformance_on_moteus",
        "profiles/test_session_checks.py::test_a_session_says_each_skipped_check_once",
        "profiles/test_session_checks.py::test_an_exo_session_skips_no_check",
        "runtime/test_attacks.py::test_a_drive_applying_a_command_never_sent_stops_the_session",
        "runtime/test_attacks.py::test_drives_reporting_thirty_newton_metres_end_in_a_named_safe_stop",
        "runtime/test_audit_motion.py::test_statuses_outside_the_range_and_over_the_speed_fail_the_audit",
        "runtime/test_frame_audit.py::test_batch_audit_equals_the_frame_by_frame_audit",
        "runtime/test_logfile.py::test_a_log_cut_anywhere_reads_as_a_truncated_prefix",
        "runtime/test_monitor.py::test_property_an_echo_is_accepted_exactly_within_the_window",
        "runtime/test_monitor.py::test_property_torques_inside_the_box_and_rate_never_trip",
        "runtime/test_safe_stop_paths.py::test_a_misbehaving_controller_is_a_controller_fault",
        "runtime/test_safe_stop_paths.py::test_failing_sends_still_end_in_a_safe_stop",
        "runtime/test_safe_stop_paths.py::test_system_exit_from_the_controller_stops_the_drives_first",
        "runtime/test_session.py::test_drive_fault_ends_in_a_safe_stop_with_a_complete_log",
        "runtime/test_session.py::test_drives_looser_than_the_safety_limits_are_refused",
        "runtime/test_session.py::test_inprocess_session_tracks_within_limits",
        "runtime/test_session.py::test_lockstep_sessions_are_repeatable",
        "runtime/test_startup_checks.py::test_a_dbc_with_a_lint_error_is_refused_before_the_session",
        "sweep/test_results.py::test_maps_are_pngs",
        "sweep/test_spec.py::test_random_axis_is_seeded_and_in_range",
        "test_cli.py::test_debug_shows_the_traceback",
        "test_config_env.py::test_every_other_variable_is_in_the_one_table_and_stays_allowed",
        "test_session_stability.py::test_default_session_is_stable_and_tracks",
    }
)
_TESTS = Path(__file__).parent


def pytest_configure(config: pytest.Config) -> None:
    # before any test module runs, and inherited by every process a test starts
    folder = tempfile.mkdtemp(prefix="exo-hil-test-key-")
    _KEY_DIR.append(folder)
    os.environ["EXOHIL_KEY_FILE"] = os.path.join(folder, "drive.key")


def _relative(path: Path) -> str:
    return path.resolve().relative_to(_TESTS.resolve()).as_posix()


def _in_slow_module(relative: str) -> bool:
    return any(relative == m or (m.endswith("/") and relative.startswith(m)) for m in SLOW_MODULES)


def _slow_is_deselected(config: pytest.Config) -> bool:
    """Whether ``-m`` drops every slow test, whatever other marks it has."""
    expr = config.getoption("markexpr", "") or ""
    if not expr:
        return False
    names = sorted(set(re.findall(r"[A-Za-z_][A-Za-z0-9_]*", expr)) - {"and", "or", "not", "slow"})
    compiled = Expression.compile(expr)
    for values in itertools.product((False, True), repeat=len(names)):
        marks = dict(zip(names, values, strict=True), slow=True)
        if compiled.evaluate(lambda name, marks=marks: marks.get(name, False)):
            return False
    return True


def pytest_ignore_collect(collection_path: Path, config: pytest.Config) -> bool | None:
    # a slow module is not even imported when -m drops slow tests (its imports, e.g.
    # dask, cost seconds of the quick loop)
    if collection_path.suffix == ".py" or collection_path.is_dir():
        try:
            relative = _relative(collection_path) + ("/" if collection_path.is_dir() else "")
        except ValueError:
            return None
        if _in_slow_module(relative) and _slow_is_deselected(config):
            return True
    return None


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    missing = [m for m in SLOW_MODULES if not (_TESTS / m).exists()]
    if missing:
        raise pytest.UsageError(f"tests/conftest.py SLOW_MODULES names no such path: {missing}")
    seen_modules, matched = set(), set()
    for item in items:
        relative = _relative(item.path)
        seen_modules.add(relative)
        name = f"{relative}::{item.nodeid.split('::', 1)[1].split('[')[0]}"
        fixtures = set(getattr(item, "fixturenames", ()))
        if name in LONG_TESTS:
            matched.add(name)
        if _in_slow_module(relative) or fixtures & SLOW_FIXTURES or name in LONG_TESTS:
            item.add_marker(pytest.mark.slow)
    stale = sorted(n for n in LONG_TESTS if n.split("::")[0] in seen_modules and n not in matched)
    if stale and not config.getoption("keyword") and not any("::" in a for a in config.args):
        raise pytest.UsageError(
            f"tests/conftest.py LONG_TESTS names tests that do not exist: {stale}"
        )


def pytest_unconfigure(config: pytest.Config) -> None:
    for folder in _KEY_DIR:
        shutil.rmtree(folder, ignore_errors=True)


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


@pytest.fixture
def vbus_dir(monkeypatch: pytest.MonkeyPatch) -> Iterator[Path]:
    """A private rendezvous directory for the cross-process bus (short path)."""
    d = Path(tempfile.mkdtemp(prefix="exovb-", dir="/tmp"))
    monkeypatch.setenv("EXOHIL_VBUS_DIR", str(d))
    monkeypatch.setenv("EXOHIL_VBUS_GRACE_S", "0.3")
    yield d
    # the test is done with its bus: its broker is ended now, not after its grace period
    # (0.3-0.6 s for every test, the suite's longest wait); gone once its lock is free
    pid = vbus.broker_pid(d)
    if pid and pid > 0 and not _gone(pid):
        os.kill(pid, signal.SIGTERM)
    deadline = time.monotonic() + 10
    while vbus.broker_pid(d) is not None and time.monotonic() < deadline:
        time.sleep(0.01)
    pid = vbus.broker_pid(d)
    if pid and pid > 0 and not _gone(pid):
        os.kill(pid, signal.SIGKILL)
    shutil.rmtree(d, ignore_errors=True)
