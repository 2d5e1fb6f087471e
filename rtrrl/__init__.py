"""rtrrl: online fine-tuning of recurrent driving policies with Real-Time Recurrent RL."""
