"""Training loops: behaviour cloning (offline) and RTRRL fine-tuning (online)."""
