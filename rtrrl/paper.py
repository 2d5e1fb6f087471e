"""The paper's headline numbers that our commands print beside their own (the report, the fine-tuning study)."""

#: CarRacing evaluation rewards after 10 laps of fine-tuning (the paper's table "PPO fine-tuning results on the
#: CarRacing environment in comparison to RTRRL"), mean ± std per cell.
CARRACING_AFTER_FINETUNING = {
    "RTRRL": {"lrcssm": (775.35, 58.93), "lru": (787.76, 58.90), "ctrnn": (747.79, 26.61)},
    "PPO": {"lrcssm": (523.21, 146.94), "lru": (826.67, 48.50), "ctrnn": (-104.43, 280.85)},
}
