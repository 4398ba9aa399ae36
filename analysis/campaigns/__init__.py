"""Campaigns: what runs races and records them (the paper's grid, boundary
explorations, the 24-exploration campaign, uniform volume checks)."""
