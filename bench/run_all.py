"""`make bench`: run every benchmark script in bench/ and print their summary lines.

Each script writes its own JSON into bench/results/; docs/benchmarks.md quotes them.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
# in the order they are worth reading; each is also runnable on its own
BENCHES = ["bus.py", "recorder.py", "sim.py", "trial.py", "kinematics.py", "policy.py", "replica.py"]


def main() -> int:
    failed = []
    for name in BENCHES:
        print(f"== {name}", flush=True)
        if subprocess.run([sys.executable, str(HERE / name)]).returncode != 0:
            failed.append(name)
    if failed:
        print(f"failed: {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
