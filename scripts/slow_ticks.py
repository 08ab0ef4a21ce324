#!/usr/bin/env python3
"""Classifies the controller's slow ticks by what the kernel did inside their compute window.

    python3 scripts/slow_ticks.py CONTROLLER_REPORT.json TRACE.txt [--list]

CONTROLLER_REPORT.json is `controller run --report`'s file (its `slow_ticks`: the ticks whose
compute exceeded the target, with CLOCK_MONOTONIC stamps); TRACE.txt is the ftrace text of the
controller's CPU over the same run, recorded with trace_clock = mono
(scripts/trace_slow_ticks.sh records both). ftrace prints microseconds, so every traced span is
widened by 1 µs at its end.

Each slow tick gets one class, the first that applies:
- `interrupt: NAMES`: an interrupt, IPI or softirq ran inside the window (the kernel's time);
- `switched out`: the controller's thread was switched away inside it (the scheduler's);
- `not in the trace`: the trace does not cover the window (its buffer overflowed);
- `nothing traced, N iterations`: the guest kernel did nothing on that CPU, so the time was
  lost to the hypervisor (a vCPU that did not run, caches it emptied) or to our own solve.
  The iterations tell which is plausible: a warm 0-iteration solve takes ~0.3–0.7 µs.
"""
import bisect
import json
import re
import sys
from collections import defaultdict

LINE = re.compile(r"^\s*(.+?)-(\d+)\s+\[(\d+)\]\s+\S+\s+(\d+)\.(\d+):\s+(\w+):\s*(.*)$")
PAIRS = {
    "local_timer_entry": ("local_timer_exit", "local timer"),
    "reschedule_entry": ("reschedule_exit", "reschedule IPI"),
    "call_function_entry": ("call_function_exit", "function-call IPI"),
    "call_function_single_entry": ("call_function_single_exit", "function-call IPI"),
    "irq_work_entry": ("irq_work_exit", "irq work"),
    "x86_platform_ipi_entry": ("x86_platform_ipi_exit", "platform IPI"),
    "irq_handler_entry": ("irq_handler_exit", None),  # named by its irq
    "softirq_entry": ("softirq_exit", None),  # named by its action
}
POINTS = {"nmi_handler": "NMI", "tlb_flush": "TLB flush"}


def fail(message):
    sys.exit(f"error: {message}")


def read_trace(path):
    """Spans (start_ns, end_ns, name) of interrupts and of the controller's time switched out,
    and the first and last stamp of the trace."""
    spans, open_spans, switched_out = [], {}, None
    first = last = None
    try:
        lines = open(path, encoding="utf-8", errors="replace")
    except OSError as e:
        fail(f"{path}: {e.strerror}")
    with lines:
        for line in lines:
            m = LINE.match(line)
            if not m:
                continue
            t = int(m.group(4)) * 10**9 + int(m.group(5).ljust(9, "0")[:9])
            event, fields = m.group(6), m.group(7)
            first = t if first is None else first
            last = t
            if event in PAIRS:
                exit_event, name = PAIRS[event]
                if name is None:
                    found = re.search(r"name=(\S+)", fields) or re.search(r"action=(\w+)", fields)
                    name = ("irq " if event.startswith("irq") else "softirq ") + (found.group(1) if found else "?")
                open_spans[exit_event] = (t, name)
            elif event in open_spans:
                start, name = open_spans.pop(event)
                spans.append((start, t + 1000, name))
            elif event in POINTS:
                spans.append((t, t + 1000, POINTS[event]))
            elif event == "sched_switch":
                if "prev_comm=controller " in fields and "next_comm=controller " not in fields:
                    switched_out = t
                elif "next_comm=controller " in fields and switched_out is not None:
                    spans.append((switched_out, t + 1000, "switched out"))
                    switched_out = None
    if first is None:
        fail(f"{path}: no trace events (was it recorded with scripts/trace_slow_ticks.sh?)")
    spans.sort()
    return spans, first, last


def classify(tick, spans, starts, first, last):
    s = tick["start_ns"]
    e = s + tick["compute_ns"]
    if s < first or e > last:
        return "not in the trace"
    # Spans are short (an interrupt, a switch of at most a few ms): look back 10 ms.
    i = bisect.bisect_left(starts, s - 10_000_000)
    hits = {name for start, end, name in spans[i : bisect.bisect_right(starts, e)] if end >= s}
    if "switched out" in hits:
        return "switched out"
    if hits:
        return "interrupt: " + ", ".join(sorted(hits))
    its = tick["iterations"]
    return f"nothing traced, {its} iteration{'s' * (its != 1)}"


def main():
    args = [a for a in sys.argv[1:] if a != "--list"]
    if len(args) != 2:
        fail("usage: slow_ticks.py CONTROLLER_REPORT.json TRACE.txt [--list]")
    try:
        report = json.load(open(args[0], encoding="utf-8"))
    except (OSError, ValueError) as e:
        fail(f"{args[0]}: {e}")
    slow = report.get("slow_ticks")
    if not isinstance(slow, dict) or not isinstance(slow.get("kept"), list):
        fail(f"{args[0]}: no slow_ticks (not a controller report, or one older than the field)")
    spans, first, last = read_trace(args[1])
    starts = [span[0] for span in spans]
    classes = defaultdict(list)
    for tick in slow["kept"]:
        c = classify(tick, spans, starts, first, last)
        classes[c].append(tick["compute_ns"])
        if "--list" in sys.argv:
            print(f"k {tick['k']:>8}  {tick['compute_ns']:>7} ns  {tick['iterations']} it  {c}")
    ticks = report.get("ticks", 0)
    print(
        f"{slow['count']} slow ticks (compute > {slow['threshold_ns']} ns) of {ticks}; "
        f"{len(slow['kept'])} kept in the report, classified against {len(spans)} traced spans"
    )
    print(f"{'ticks':>7} {'share':>7} {'compute p50':>12} {'max':>9}  class")
    for name, times in sorted(classes.items(), key=lambda kv: -len(kv[1])):
        times.sort()
        share = len(times) / max(1, len(slow["kept"]))
        print(f"{len(times):>7} {share:>6.1%} {times[len(times) // 2]:>9} ns {times[-1]:>6} ns  {name}")


if __name__ == "__main__":
    main()
