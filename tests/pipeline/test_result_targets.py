"""The results page's targets: judged on every evaluation seed's trials pooled."""

import json

from hannes_imitation.evaluate import rate_entry
from hannes_imitation.results_doc import seed_reports, target_lines


def _report(out, folder: str, seed: int, overall: tuple[int, int], handover: tuple[int, int]):
    (out / folder).mkdir(parents=True)
    table = {"overall": rate_entry(*overall), "scenarios": {"handover": rate_entry(*handover)}}
    (out / folder / "results.json").write_text(json.dumps({"seed": seed, "table": table}))


def test_targets_pool_the_seeds_and_compare_the_handover_on_common_seeds(tmp_path):
    _report(tmp_path, "policy_unseen", 1000, (61, 75), (20, 25))
    _report(tmp_path, "policy_unseen_seed2000", 2000, (57, 75), (21, 25))
    _report(tmp_path, "policy_unseen_seed3000", 3000, (75, 75), (25, 25))  # no servo at 3000
    _report(tmp_path, "visual_servo_unseen", 1000, (60, 75), (20, 25))
    _report(tmp_path, "visual_servo_unseen_seed2000", 2000, (60, 75), (20, 25))
    assert sorted(seed_reports(tmp_path, "policy_unseen")) == [1000, 2000, 3000]
    lines = target_lines(tmp_path)
    # (61 + 57 + 75) / 225 = 86 %; seed 1000 alone (81 %) and 2000 alone (76 %) would differ
    assert lines[0] == (
        "- policy_unseen: 86 % [81–90], 193/225, evaluation seeds 1000, 2000, 3000, against a "
        "target of 80 %: met."
    )
    # the handover on the seeds both were run at: 41/50 against 40/50, seed 3000 left out
    assert lines[1] == (
        "- handover, unseen objects, on the same scenes: the policy (82 % [69–90], 41/50, "
        "evaluation seeds 1000, 2000) is ahead of the visual servo (80 % [67–89], 40/50)."
    )


def test_a_missed_target_says_by_how_much(tmp_path):
    _report(tmp_path, "policy_seen", 1000, (150, 225), (40, 75))
    assert target_lines(tmp_path)[0].endswith("against a target of 85 %: missed by 18.3 points.")
