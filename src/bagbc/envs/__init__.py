"""bagbc's own ManiSkill3 tasks; importing this package registers them with gymnasium."""
