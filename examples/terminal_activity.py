"""How active are the terminal constraints, and what do they change? (README comparison table)

Run: ``python examples/terminal_activity.py``. Runs the ``nominal`` and ``no-terminal`` scenarios
and prints how often (6d) and (6e) are active at the solution, how often the no-terminal solution
violates them, and the largest state difference between the two closed loops.
"""

from __future__ import annotations

import numpy as np

from kitempfc.sim.scenarios import run_scenario


def main() -> None:
    with_tc = run_scenario("nominal")
    without = run_scenario("no-terminal")
    active_6d = np.mean(with_tc.terminal_6d > -1e-6)
    active_6e = np.mean(with_tc.terminal_6e < 1e-6)
    violated_6d = np.mean(without.terminal_6d > 1e-6)
    violated_6e = np.mean(without.terminal_6e < -1e-6)
    diff = np.max(np.abs(with_tc.q - without.q))
    print(f"(6d) active in {100 * active_6d:.0f} % of the steps, (6e) in {100 * active_6e:.0f} %")
    print(f"without them, (6d) would be violated in {100 * violated_6d:.0f} %, (6e) in {100 * violated_6e:.0f} %")
    print(f"largest |q_nominal - q_no-terminal| over the run: {diff:.2e} rad")


if __name__ == "__main__":
    main()
