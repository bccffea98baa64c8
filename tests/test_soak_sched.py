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
