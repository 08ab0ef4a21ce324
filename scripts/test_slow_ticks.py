#!/usr/bin/env python3
"""Specification of scripts/slow_ticks.py: which slow tick gets which class. Run by
scripts/test.sh (`python3 scripts/test_slow_ticks.py`)."""
import importlib.util
import json
import os
import subprocess
import sys
import tempfile
import unittest

HERE = os.path.dirname(os.path.abspath(__file__))
spec = importlib.util.spec_from_file_location("slow_ticks", os.path.join(HERE, "slow_ticks.py"))
slow_ticks = importlib.util.module_from_spec(spec)
spec.loader.exec_module(slow_ticks)

# A trace of CPU 1 as ftrace prints it (trace_clock = mono: seconds, microseconds).
TRACE = """\
# tracer: nop
#           TASK-PID     CPU#  |||||  TIMESTAMP  FUNCTION
          <idle>-0       [001] d..2.  1000.000001: sched_switch: prev_comm=swapper/1 prev_pid=0 prev_prio=120 prev_state=R ==> next_comm=trainer next_pid=90 next_prio=120
      controller-77      [001] d.h1.  1000.000011: local_timer_entry: vector=236
      controller-77      [001] d.h1.  1000.000013: local_timer_exit: vector=236
      controller-77      [001] d.h1.  1000.001009: irq_handler_entry: irq=36 name=virtio1-req.0
      controller-77      [001] d.h1.  1000.001011: irq_handler_exit: irq=36 ret=handled
      controller-77      [001] d..2.  1000.002011: sched_switch: prev_comm=controller prev_pid=77 prev_prio=19 prev_state=R+ ==> next_comm=migration/1 next_pid=20 next_prio=0
     migration/1-20      [001] d..2.  1000.002015: sched_switch: prev_comm=migration/1 prev_pid=20 prev_prio=0 prev_state=S ==> next_comm=controller next_pid=77 next_prio=19
         trainer-90      [001] ..s1.  1000.003005: softirq_entry: vec=1 [action=TIMER]
         trainer-90      [001] ..s1.  1000.003006: softirq_exit: vec=1 [action=TIMER]
      controller-77      [001] d..2.  1000.009000: sched_switch: prev_comm=controller prev_pid=77 prev_prio=19 prev_state=S ==> next_comm=trainer next_pid=90 next_prio=120
"""

US = 1000
T0 = 1000 * 10**9  # the trace's 1000.000000 s, in ns


def tick(k, start_us, compute_ns, iterations=0):
    return {"k": k, "start_ns": T0 + int(start_us * US), "compute_ns": compute_ns, "iterations": iterations, "rehearsed": True}


class Classes(unittest.TestCase):
    def setUp(self):
        self.dir = tempfile.TemporaryDirectory()
        self.trace = os.path.join(self.dir.name, "trace.txt")
        with open(self.trace, "w", encoding="utf-8") as f:
            f.write(TRACE)
        self.spans, self.first, self.last = slow_ticks.read_trace(self.trace)
        self.starts = [s[0] for s in self.spans]

    def tearDown(self):
        self.dir.cleanup()

    def classify(self, t):
        return slow_ticks.classify(t, self.spans, self.starts, self.first, self.last)

    def test_an_interrupt_inside_the_window_is_the_kernels(self):
        self.assertEqual(self.classify(tick(1, 10, 5_000)), "interrupt: local timer")

    def test_an_interrupt_that_began_before_the_window_and_ran_into_it_counts(self):
        # irq 36 ran 1009–1011 µs (+1 µs of print resolution); the window starts at 1011.5 µs.
        self.assertEqual(self.classify(tick(2, 1011.5, 800)), "interrupt: irq virtio1-req.0")

    def test_an_interrupt_that_ended_before_the_window_does_not(self):
        self.assertEqual(self.classify(tick(3, 1015, 3_000, iterations=1)), "nothing traced, 1 iteration")

    def test_a_switch_away_inside_the_window_is_the_schedulers(self):
        self.assertEqual(self.classify(tick(4, 2010, 6_000)), "switched out")

    def test_a_softirq_is_named_by_its_action(self):
        self.assertEqual(self.classify(tick(5, 3004, 2_500)), "interrupt: softirq TIMER")

    def test_a_window_with_nothing_in_the_guest_names_its_iterations(self):
        self.assertEqual(self.classify(tick(6, 5000, 12_000)), "nothing traced, 0 iterations")

    def test_a_window_outside_the_trace_is_said_to_be_so(self):
        self.assertEqual(self.classify(tick(7, 20_000, 3_000)), "not in the trace")


class CommandLine(unittest.TestCase):
    def run_script(self, *args):
        return subprocess.run(
            [sys.executable, os.path.join(HERE, "slow_ticks.py"), *args], capture_output=True, text=True
        )

    def test_it_prints_a_row_per_class_with_its_count(self):
        with tempfile.TemporaryDirectory() as d:
            trace, report = os.path.join(d, "trace.txt"), os.path.join(d, "controller.json")
            with open(trace, "w", encoding="utf-8") as f:
                f.write(TRACE)
            kept = [tick(1, 10, 5_000), tick(2, 5000, 12_000), tick(3, 6000, 9_000)]
            with open(report, "w", encoding="utf-8") as f:
                json.dump({"ticks": 10_000, "slow_ticks": {"threshold_ns": 2000, "count": 3, "kept": kept}}, f)
            done = self.run_script(report, trace)
            self.assertEqual(done.returncode, 0, done.stderr)
            self.assertIn("3 slow ticks (compute > 2000 ns) of 10000", done.stdout)
            self.assertRegex(done.stdout, r"\n\s+2\s+66\.7%\s+12000 ns\s+12000 ns  nothing traced, 0 iterations")
            self.assertRegex(done.stdout, r"\n\s+1\s+33\.3%\s+5000 ns\s+5000 ns  interrupt: local timer")

    def test_a_report_without_slow_ticks_is_refused_by_name(self):
        with tempfile.TemporaryDirectory() as d:
            report = os.path.join(d, "plant.json")
            with open(report, "w", encoding="utf-8") as f:
                json.dump({"ticks": 5, "misses": 0}, f)
            done = self.run_script(report, report)
            self.assertNotEqual(done.returncode, 0)
            self.assertIn("plant.json: no slow_ticks", done.stderr)

    def test_a_missing_trace_is_named(self):
        with tempfile.TemporaryDirectory() as d:
            report = os.path.join(d, "controller.json")
            with open(report, "w", encoding="utf-8") as f:
                json.dump({"slow_ticks": {"threshold_ns": 2000, "count": 0, "kept": []}}, f)
            done = self.run_script(report, os.path.join(d, "absent.txt"))
            self.assertNotEqual(done.returncode, 0)
            self.assertIn("absent.txt: No such file or directory", done.stderr)


if __name__ == "__main__":
    unittest.main()
