"""Headless GMT training (teacher PPO with Motion MoE, DAgger student). Code lives under training/."""
