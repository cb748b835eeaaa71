#!/usr/bin/env python3
"""The reliability table of docs/reliability.md, made from a CI run's own ctest logs.

usage: scripts/reliability_table.py [--fuzz FUZZ_TREE] TREE [TREE ...] > table.md

Each TREE is a build folder that ctest ran in (its Testing/Temporary/LastTest.log). The tests
print what they try and what they guard:
  [tried] <entry point> | <input> | <outcome>     (tests/cpp/reliability.hpp, tests/python/conftest.py)
  [fixed] <finding>                               (a regression test of a finding that was fixed)
The table lists, per interface and entry point, every input tried with its outcome and the
trees (sanitizers) in which the test that tried it passed; the sanitizer builds that ran with
their test counts; and the fixed findings with the trees whose run of their test passed.
With --fuzz, the fuzz stage's summary (FUZZ_TREE/fuzz_summary.txt, written by
scripts/ci-fuzz.sh: executions, coverage and findings per target) and the regression inputs
kept under tests/fuzz/regressions/ with the trees whose "fuzz-replay: <target>" test passed.
Exit status 1 when a log holds a failed test or the fuzz stage a finding (the table is
still written).
"""
import collections
import os
import re
import sys


def read_log(tree):
    """[(test name, passed, output)] of a tree's LastTest.log."""
    path = os.path.join(tree, "Testing", "Temporary", "LastTest.log")
    text = open(path, encoding="utf-8", errors="replace").read()
    tests = []
    for block in re.split(r"\n-{58}\n\n", text):
        m = re.search(r"^\d+/\d+ Test: (.*)$", block, re.M)
        if not m:
            continue
        out = re.search(r"^Output:\n-{58}\n(.*?)<end of output>", block, re.S | re.M)
        passed = re.search(r"^Test Passed\.", block, re.M) is not None
        tests.append((m.group(1).strip(), passed, out.group(1) if out else ""))
    return tests


REPO = os.path.realpath(os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
PYTEST_TMP = re.compile(r"/tmp/pytest-of-[^/]+/pytest-\d+/[^/\s]+")
TEMP_NAME = re.compile(r"\.tmp\.\d+\.\d+\.\d+")


def normalise(text, tree):
    """Paths that differ between trees and runs, written the same way: <build>/ for the tree's
    folder, <tmp>/ for a pytest temp folder, paths in the source tree relative to it."""
    text = text.replace(os.path.realpath(tree) + "/", "<build>/").replace(os.path.abspath(tree) + "/", "<build>/")
    text = PYTEST_TMP.sub("<tmp>", text)
    text = TEMP_NAME.sub(".tmp.<pid>.<n>.<r>", text)  # write_file_atomically's temp names
    return text.replace(REPO + "/", "")


def shorten(text, n=150):
    return text if len(text) <= n else text[:n - 3] + "..."


def sanitizer(tree):
    try:
        for line in open(os.path.join(tree, "CMakeCache.txt"), encoding="utf-8"):
            if line.startswith("CHANGEDET_SANITIZE:"):
                return line.split("=", 1)[1].strip()
    except OSError:
        pass
    return ""


def label(tree):
    s = sanitizer(tree)
    return {"": "Release", "address,undefined": "ASan+UBSan", "thread": "TSan"}.get(s, s or "Release")


def interface(test, entry):
    if entry.startswith("changedet "):
        return "CLI"
    if test.startswith("python:"):
        return "Python"
    return "C++"


def esc(s):
    return s.replace("|", "\\|")


FUZZ_LINE = re.compile(r"^fuzz (\S+): runs (\S+) in (\S+) s, coverage (\S+) edges, corpus (\S+) inputs, findings (\d+)")


def fuzz_table(fuzz_tree, runs):
    """Markdown lines for the fuzz stage, and whether it had a finding."""
    lines, bad = [], False
    summary = os.path.join(fuzz_tree, "fuzz_summary.txt")
    rows = []
    if os.path.exists(summary):
        for line in open(summary, encoding="utf-8"):
            m = FUZZ_LINE.match(line.strip())
            if m:
                rows.append(m.groups())
                bad |= m.group(6) != "0" or "exit" in line
    lines.append(f"### Fuzzing (`{os.path.basename(os.path.normpath(fuzz_tree))}`, libFuzzer + ASan + UBSan)\n")
    if not rows:
        lines.append(f"No fuzz summary in `{summary}`.\n")
        return lines, True
    lines.append("| target | executions | seconds | executions/s | coverage (edges) | corpus | findings |")
    lines.append("|---|---|---|---|---|---|---|")
    total = 0
    for target, n, secs, cov, corp, found in rows:
        rate = f"{int(n) / max(1, int(secs)):,.0f}" if n.isdigit() and secs.isdigit() else "?"
        total += int(n) if n.isdigit() else 0
        lines.append(f"| `fuzz_{target}` | {int(n):,} | {secs} | {rate} | {cov} | {corp} | {found} |"
                     if n.isdigit() else f"| `fuzz_{target}` | {n} | {secs} | ? | {cov} | {corp} | {found} |")
    lines.append(f"| all {len(rows)} | {total:,} | | | | | |\n")
    # Regression inputs: the findings' inputs, replayed by "fuzz-replay: <target>" in every tree.
    reg_root = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests", "fuzz", "regressions")
    if os.path.isdir(reg_root):
        lines.append("Regression inputs (the inputs of fixed findings, `tests/fuzz/regressions/`), replayed by "
                     "`fuzz-replay: <target>`:\n")
        lines.append("| target | input | replay passed in |")
        lines.append("|---|---|---|")
        for target in sorted(os.listdir(reg_root)):
            passed = [lab for _, lab, tests in runs
                      if any(n == f"fuzz-replay: {target}" and p for n, p, _ in tests)]
            for f in sorted(os.listdir(os.path.join(reg_root, target))):
                lines.append(f"| `{target}` | `{f}` | {', '.join(passed) or '**not run**'} |")
        lines.append("")
    return lines, bad


def main(argv):
    fuzz_tree = None
    if len(argv) >= 2 and argv[0] == "--fuzz":
        fuzz_tree, argv = argv[1], argv[2:]
    trees = argv
    if not trees:
        sys.exit(__doc__)
    runs = [(tree, label(tree), read_log(tree)) for tree in trees]
    # (interface, entry) -> {(input, outcome): set of labels that passed it}
    rows = collections.OrderedDict()
    tests_of = {}
    fixed = collections.OrderedDict()
    failed_any = False
    for tree, lab, tests in runs:
        for name, passed, out in tests:
            failed_any |= not passed
            for line in normalise(out, tree).splitlines():
                m = re.match(r"\[tried\] (.*?) \| (.*?) \| (.*)$", line.strip())
                if m:
                    entry, what, outcome = m.groups()
                    outcome = shorten(outcome)
                    key = (interface(name, entry), entry)
                    cell = rows.setdefault(key, collections.OrderedDict()).setdefault((what, outcome), set())
                    tests_of[(key, what, outcome)] = name
                    if passed:
                        cell.add(lab)
                m = re.match(r"\[fixed\] (.*)$", line.strip())
                if m:
                    f = fixed.setdefault(m.group(1), {"test": name, "passed": set()})
                    if passed:
                        f["passed"].add(lab)

    print("<!-- generated by scripts/reliability_table.py from the ctest logs of: "
          + ", ".join(f"{t} ({lab})" for t, lab, _ in runs) + " -->")
    print("### Sanitizer builds that ran\n")
    print("| tree | build | tests | passed | failed |")
    print("|---|---|---|---|---|")
    for tree, lab, tests in runs:
        ok = sum(1 for _, p, _ in tests if p)
        print(f"| `{os.path.basename(os.path.normpath(tree))}` | {lab} | {len(tests)} | {ok} | {len(tests) - ok} |")

    n_inputs = sum(len(v) for v in rows.values())
    print(f"\n### Inputs tried per entry point ({len(rows)} entry points, {n_inputs} inputs)\n")
    print("Outcome: the exception (C++), Python exception, or exit code and stderr line (CLI), "
          "or the documented behaviour the test checked. *Passed in*: the builds whose run of the "
          "test passed.\n")
    for iface in ("C++", "Python", "CLI"):
        keys = [k for k in rows if k[0] == iface]
        if not keys:
            continue
        print(f"#### {iface}\n")
        print("| entry point | input | outcome | passed in |")
        print("|---|---|---|---|")
        for key in keys:
            for (what, outcome), labs in rows[key].items():
                order = [lab for _, lab, _ in runs if lab in labs]
                print(f"| `{esc(key[1])}` | {esc(what)} | {esc(outcome)} | {', '.join(order) or '**failed**'} |")
        print()

    if fixed:
        print("### Findings fixed (each guarded by a test of this run)\n")
        print("| finding | test | passed in |")
        print("|---|---|---|")
        for what, f in fixed.items():
            order = [lab for _, lab, _ in runs if lab in f["passed"]]
            print(f"| {esc(what)} | `{esc(f['test'])}` | {', '.join(order) or '**failed**'} |")
        print()
    if fuzz_tree:
        lines, bad = fuzz_table(fuzz_tree, runs)
        failed_any |= bad
        print("\n".join(lines))
    return 1 if failed_any else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
