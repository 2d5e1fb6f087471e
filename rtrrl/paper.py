"""The paper's headline numbers that our commands print beside their own (the report, the fine-tuning study)."""

#: CarRacing evaluation rewards after 10 laps of fine-tuning (the paper's table "PPO fine-tuning results on the
#: CarRacing environment in comparison to RTRRL"), mean ± std per cell.
CARRACING_AFTER_FINETUNING = {
    "RTRRL": {"lrcssm": (775.35, 58.93), "lru": (787.76, 58.90), "ctrnn": (747.79, 26.61)},
    "PPO": {"lrcssm": (523.21, 146.94), "lru": (826.67, 48.50), "ctrnn": (-104.43, 280.85)},
}

#: CarRacing after a steering shift δ_s = 0.2 (the paper's table "Results for distribution shift experiments"):
#: the evaluation of the pretrained model, of the pretrained model with the shift, and after fine-tuning with it;
#: (mean, std) per cell.
CARRACING_SHIFT = {"lrcssm": ((-362.68, 243.39), (-390.99, 164.79), (-87.98, 440.85)),
                   "lru": ((180.92, 399.34), (-290.46, 433.17), (-116.04, 9.81)),
                   "ctrnn": ((-229.50, 315.11), (-422.73, 390.61), (143.16, 502.11))}
