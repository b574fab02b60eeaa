"""Batched sweeps: chunks of scenarios mapped in fixed-width groups over every device,
resumable from their chunk files."""
