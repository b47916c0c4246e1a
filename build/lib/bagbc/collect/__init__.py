"""Collecting expert demonstrations in ManiSkill3's trajectory format."""
