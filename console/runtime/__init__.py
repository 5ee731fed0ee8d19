"""Clocks, the dual-rate scheduler, control loops, recording and replay."""
