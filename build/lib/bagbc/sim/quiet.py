"""Keep ManiSkill3's expected start-up messages off the user's terminal.

On a machine without CUDA, ManiSkill3 warns that it falls back to the CPU render device, and
that it is "not installed with git"; both are expected and say nothing useful to a bagbc user.
Set BAGBC_VERBOSE_SIM=1 to see them.
"""

import logging
import os
import warnings


def quiet_maniskill() -> None:
    if os.environ.get("BAGBC_VERBOSE_SIM") == "1":
        return
    from mani_skill.utils import logging_utils  # configures the "mani_skill" logger on import

    logging_utils.logger.setLevel(logging.ERROR)
    warnings.filterwarnings("ignore", module=r"mani_skill\..*")
    warnings.filterwarnings("ignore", message=r".*env\.\w+ to get variables from other wrappers.*")
    warnings.filterwarnings("ignore", category=UserWarning, module=r"gymnasium\..*")
