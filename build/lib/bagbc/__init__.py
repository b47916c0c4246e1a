"""bagbc: bagged behaviour cloning for generalisable manipulation."""
__version__ = "0.1.0"

__all__ = ["Policy"]


def __getattr__(name: str):
    # ``from bagbc import Policy`` without importing torch and ManiSkill3 for ``import bagbc``
    if name == "Policy":
        from bagbc.policy import Policy

        return Policy
    raise AttributeError(f"module 'bagbc' has no attribute {name!r}")
