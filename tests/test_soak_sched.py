"""bench/soak.py's account of a loop stall: the machine's load, the host, or the daemon's own.

runqueue.log holds, every 20 ms, the loop thread's CPU and run-queue time (ns), the CPU it is on and
each CPU's steal (/proc/stat's 10 ms ticks). A stall the loop spent off its CPU while that CPU was
stolen by the hypervisor is the host's; one it spent waiting for a CPU is the load's; the rest is
the daemon's own and counts against it.
"""

import argparse

from service_helpers import soak_module

PERIOD = 1 / 40
PID = 4242


def soak_reading(tmp_path, lines):
    soak = soak_module()
    (tmp_path / "runqueue.log").write_text("".join(line + "\n" for line in lines))
    s = soak.Soak(argparse.Namespace(seed=1, short=True, minutes=1.0, workdir=str(tmp_path), log=None,
                                     as_sampled=False))
    s.thread_ids = {"4243": "capture"}
    return s, s.runqueue_samples()


def line(t, run_ms, wait_ms, cpu, steal, capture_ms=0):
    return (f"{t:.4f} {PID} {int(run_ms * 1e6)} {int(wait_ms * 1e6)} cpu={cpu} steal={steal[0]},{steal[1]} "
            f"4243:{int(capture_ms * 1e6)}:0")


def test_a_stall_while_the_loops_cpu_was_stolen_is_the_hosts(tmp_path):
    # 100 ms with 4 ms of CPU and 7 on the run queue; CPU 1, the loop's, stolen 9 ticks meanwhile
    s, rq = soak_reading(tmp_path, [line(10.00, 100, 50, 1, (500, 700)), line(10.14, 104, 57, 1, (500, 709))])
    assert s.stolen(rq, PID, 10.01, 10.11) == 0.09
    assert s.stall_cause(rq, PID, 0.100, 10.11, PERIOD) == "steal"


def test_steal_on_the_other_cpu_does_not_excuse_the_loop(tmp_path):
    s, rq = soak_reading(tmp_path, [line(10.00, 100, 50, 1, (500, 700)), line(10.14, 104, 57, 1, (509, 700))])
    assert s.stolen(rq, PID, 10.01, 10.11) == 0.0
    assert s.stall_cause(rq, PID, 0.100, 10.11, PERIOD) == "own"


def test_a_stall_spent_waiting_for_a_cpu_is_the_machines_load(tmp_path):
    s, rq = soak_reading(tmp_path, [line(10.00, 100, 50, 0, (500, 700)), line(10.14, 104, 110, 0, (500, 700))])
    assert s.stall_cause(rq, PID, 0.100, 10.11, PERIOD) == "run queue"


def test_the_other_threads_are_named_by_the_daemons_status(tmp_path):
    s, rq = soak_reading(tmp_path, [line(10.00, 100, 50, 0, (500, 700), capture_ms=30),
                                    line(10.14, 104, 57, 0, (500, 700), capture_ms=95)])
    (name, cpu_s, wait_s), = s.threads_in(rq, PID, 10.01, 10.11)
    assert name == "capture" and abs(cpu_s - 0.065) < 1e-9 and wait_s == 0.0


def test_an_older_log_without_steal_still_reads(tmp_path):
    s, rq = soak_reading(tmp_path, [f"10.0000 {PID} 100000000 50000000", f"10.1400 {PID} 104000000 57000000"])
    assert s.loop_waits(rq, PID, 10.01, 10.11) == (0.007, 0.004)
    assert s.stolen(rq, PID, 10.01, 10.11) is None
    assert s.stall_cause(rq, PID, 0.100, 10.11, PERIOD) == "own"


def test_major_page_faults_in_a_stall_are_counted_for_the_loop_and_the_process(tmp_path):
    s, rq = soak_reading(tmp_path, [f"10.0000 {PID} 100000000 50000000 cpu=0 steal=500,700 mf=3,40 4243:0:0",
                                    f"10.1400 {PID} 104000000 57000000 cpu=0 steal=500,700 mf=5,47 4243:0:0"])
    assert s.page_faults(rq, PID, 10.01, 10.11) == (2, 7)
    assert s.threads_in(rq, PID, 10.01, 10.11)[0][0] == "capture"  # the other threads still read after mf=


def test_steal_must_cover_all_of_a_stalls_excess_over_one_period_to_explain_it(tmp_path):
    # 100 ms: 75 ms beyond one period; the loop's CPU stolen 40 ms of it (half the excess would have done before)
    s, rq = soak_reading(tmp_path, [line(10.00, 100, 50, 1, (500, 700)), line(10.14, 104, 51, 1, (500, 704))])
    assert s.stolen(rq, PID, 10.01, 10.13) == 0.04
    assert not s.steal_explains(rq, PID, 0.100, 10.11, PERIOD)
    assert s.stall_cause(rq, PID, 0.100, 10.11, PERIOD) == "own"
    s, rq = soak_reading(tmp_path, [line(10.00, 100, 50, 1, (500, 700)), line(10.14, 104, 51, 1, (500, 708))])
    assert s.steal_explains(rq, PID, 0.100, 10.11, PERIOD)  # 80 ms stolen >= 75


def test_steal_from_samples_far_outside_the_stall_explains_nothing(tmp_path):
    # the sampler itself was 200 ms late: the 90 ms it saw stolen may lie anywhere in its 300 ms
    s, rq = soak_reading(tmp_path, [line(10.00, 100, 50, 1, (500, 700)), line(10.30, 104, 51, 1, (500, 709))])
    assert s.stolen(rq, PID, 10.01, 10.13) is None
    assert not s.steal_explains(rq, PID, 0.100, 10.11, PERIOD)


def test_a_loop_that_moved_between_cpus_is_excused_only_by_the_least_stolen_of_them(tmp_path):
    s, rq = soak_reading(tmp_path, [line(10.00, 100, 50, 0, (500, 700)), line(10.07, 102, 50, 1, (509, 700)),
                                    line(10.14, 104, 51, 1, (509, 709))])
    assert s.stolen(rq, PID, 10.01, 10.13) == 0.09  # each stolen 90 ms
    s, rq = soak_reading(tmp_path, [line(10.00, 100, 50, 0, (500, 700)), line(10.07, 102, 50, 1, (509, 700)),
                                    line(10.14, 104, 51, 1, (509, 701))])
    assert s.stolen(rq, PID, 10.01, 10.13) == 0.01


def verdict(tmp_path, lines, stalls):
    s, rq = soak_reading(tmp_path, lines)
    s.procs, s.t0 = [{"pid": PID, "start": 0.0, "end": None}], 0.0
    return s.loop_stall_verdict(stalls, rq, PERIOD)


def test_the_loop_stall_bar_leaves_out_only_what_measured_steal_explains_and_says_both_in_one_line(tmp_path):
    lines = [line(10.00 + 0.02 * i, 100 + i, 50, 1, (500, 700 + (3 if i >= 5 else 0))) for i in range(20)]
    # 50 ms (2 periods) at 10.11 with 30 ms stolen on the loop's CPU; 25 ms elsewhere with none
    v = verdict(tmp_path, lines, [(0.050, 10.11, 9), (0.025, 10.31, 20)])
    assert v["met"] and v["judged_periods"] == 1.0 and v["raw_steal_ms"] == 30.0
    assert "raw longest 50 ms = 2.0 periods at +10 s" in v["line"] and "steal measured 30 ms: raw NOT met" in v["line"]
    assert v["line"].endswith("longest not explained by steal 25 ms = 1.0 periods at +10 s: met -> bar met")
    # the same 50 ms with no steal measured in it fails the bar; so does exactly 2 periods, whatever else
    lines = [line(10.00 + 0.02 * i, 100 + i, 50, 1, (500, 700)) for i in range(20)]
    v = verdict(tmp_path, lines, [(0.050, 10.11, 9), (0.025, 10.31, 20)])
    assert not v["met"] and v["judged_periods"] == 2.0 and v["line"].endswith("-> bar NOT met")
