"""Drop and recovery after a distribution shift, read from a shift run's lap summaries (laps.jsonl rows with
`return`, `steps` and `steering_shifted`, the number of the lap's steps that were shifted)."""

from __future__ import annotations


def shift_milestones(laps: list[dict]) -> dict | None:
    """{"initial": the last un-shifted lap's return, "first_after_shift": the first fully shifted lap's,
    "best_after_shift": the best fully shifted lap's}; None if the run has no lap of either kind. A lap in which
    the shift began counts as neither."""
    before = [lap for lap in laps if not lap.get("steering_shifted")]
    after = [lap for lap in laps if lap.get("steering_shifted", 0) >= lap["steps"]]
    if not (before and after):
        return None
    return {"initial": before[-1]["return"], "first_after_shift": after[0]["return"],
            "best_after_shift": max(lap["return"] for lap in after)}


def recovered(initial: float, best_after_shift: float) -> bool:
    """Recovered: the best shifted lap within 10 % of the last un-shifted one (best ≥ initial − 0.1·|initial|)."""
    return best_after_shift >= initial - 0.1 * abs(initial)
