"""Model configuration (one dataclass, saved with every checkpoint) and the named presets."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass


#: The model families (``ModelConfig.family``) and the observation mode each reads: point clouds
#: train the PointNet+Transformer, ManiSkill3's state vector the MLP (the classes:
#: :data:`bagbc.model.FAMILIES`).
FAMILY_OBS_MODES: dict[str, str] = {"pointnet-transformer": "pointcloud", "mlp": "state"}

#: The architecture fields only one family has (the others, dimensions, units, members and seeds,
#: are every family's); a model's saved config leaves out the other family's.
MLP_FIELDS = ("mlp_hidden",)
POINTNET_FIELDS = ("pn_hidden", "embed_dim", "heads", "head_dim", "mlp_dim", "blocks", "dropout",
                   "attn_prob_dropout", "attn_out_dropout", "head_hidden", "head_dropout", "xyz_scale")


@dataclass
class ModelConfig:
    """Every width, depth, head count and dropout of a learner: the PointNet+Transformer (family
    "pointnet-transformer", point clouds) or the state MLP (family "mlp", ManiSkill3 states; of the
    architecture fields below it has only ``mlp_hidden``)."""

    family: str = "pointnet-transformer"
    """'pointnet-transformer' (point clouds: :class:`bagbc.model.ensemble.Ensemble`) or 'mlp'
    (ManiSkill3's state vector: :class:`bagbc.model.mlp.StateMLP`). Set by the model preset; the
    training data's observation mode must be the family's."""
    state_dim: int = 38
    """Agent-state width from the dataset (without the task one-hot)."""
    action_dim: int = 13
    """Action width."""
    num_groups: int = 3
    """Segmentation masks C; the model has C + 2 PointNets (each mask, background, whole cloud)."""
    num_tasks: int = 0
    """Tasks of a multi-task model; with 2 or more, a one-hot task id is appended to the state."""
    pn_hidden: int = 256
    """Per-point MLP widths of each PointNet (in -> pn_hidden -> pn_hidden)."""
    embed_dim: int = 256
    """Token width: each PointNet's and the state MLP's output, and the Transformer's width."""
    heads: int = 4
    """Attention heads."""
    head_dim: int = 32
    """Width of each attention head (the baseline's latent_dim)."""
    mlp_dim: int = 1024
    """Hidden width of each Transformer block's MLP."""
    blocks: int = 6
    """Transformer blocks (post-norm)."""
    dropout: float = 0.1
    """Dropout at each Transformer block's three sites, as ManiSkill-Learn's baseline: the attention
    probabilities, the attention output, and after the block's MLP."""
    attn_prob_dropout: float | None = None
    """Dropout on the attention probabilities only (unset: ``dropout``)."""
    attn_out_dropout: float | None = None
    """Dropout on the attention output only (unset: ``dropout``)."""
    head_hidden: int = 256
    """Hidden width of the action head (embed_dim -> head_hidden -> action)."""
    mlp_hidden: tuple[int, ...] = (256, 256)
    """The mlp family's hidden widths (state -> 256 -> 256 -> action, ReLU between: ManiSkill3's
    state BC baseline's, examples/baselines/bc/bc.py)."""
    head_dropout: float = 0.0
    """Dropout before each of the head's two linear layers (the ensemble paper's robust learner: 0.15)."""
    xyz_scale: float = 1.0
    """Point coordinates are multiplied by this before the PointNets (metres -> decimetres at 10)."""
    state_input: str = "standardised"
    """What the network sees of the agent state: ``raw`` (ManiSkill-Learn: the state goes into the
    PointNets and the state MLP as it is, mani_skill_learn/networks/backbones/pointnet.py) or
    ``standardised`` (minus the training data's mean, over its std: bagbc's choice)."""
    loss: str = "standardised"
    """Units the network predicts actions in, and so the MSE's: ``raw`` (ManiSkill-Learn's BC:
    tanh scaled to the env's action range, MSE on the actions as recorded,
    mani_skill_learn/methods/brl/bc.py) or ``standardised`` (per-dimension standardised actions:
    bagbc's choice). Saved with the model, so evaluation acts the same way."""
    feature_diversity: bool = False
    """Project each member's global feature by its own fixed random orthogonal basis (the ensemble paper §2.4)."""
    members: int = 1
    """Ensemble members M, held as stacked weights."""
    seed: int = 0
    """Initialisation seed; member j's weights, basis and dropout masks depend only on (seed, j)."""
    member_offset: int = 0
    """Index of this module's first member within the whole ensemble (members trained apart, e.g.
    on Ray workers, are the same networks as when trained together)."""

    @property
    def state_in(self) -> int:
        return self.state_dim + (self.num_tasks if self.num_tasks > 1 else 0)

    @property
    def num_pointnets(self) -> int:
        return self.num_groups + 2

    def replace(self, **kw) -> "ModelConfig":
        return dataclasses.replace(self, **kw)

    @property
    def obs_mode(self) -> str:
        """The observation mode the family reads ('pointcloud' or 'state')."""
        return FAMILY_OBS_MODES[self.family]

    def foreign_fields(self) -> tuple[str, ...]:
        """The other family's architecture fields (unused by this config's model)."""
        return POINTNET_FIELDS if self.family == "mlp" else MLP_FIELDS

    def to_dict(self) -> dict:
        """Every field the family uses (the saved form; :meth:`from_dict` reads it back)."""
        foreign = self.foreign_fields()
        return {k: v for k, v in dataclasses.asdict(self).items() if k not in foreign}

    @staticmethod
    def from_dict(d: dict) -> "ModelConfig":
        """From :meth:`to_dict` (a model.json): JSON lists back to tuples; a model from before
        ``family`` existed is a PointNet+Transformer (the default)."""
        names = {f.name for f in dataclasses.fields(ModelConfig)}
        d = {k: v for k, v in d.items() if k in names}
        if "mlp_hidden" in d:
            d["mlp_hidden"] = tuple(int(w) for w in d["mlp_hidden"])
        return ModelConfig(**d)


#: Named architectures. Data-dependent fields (state/action dims, groups) are filled in later.
PRESETS: dict[str, dict] = {
    # ManiSkill-Learn's challenge baseline, exactly.
    "baseline": {},
    # the ensemble paper §2.3: dropout p = 0.15 before the head's last two linear layers.
    "robust": dict(head_dropout=0.15),
    # the super-convergence paper A.2.1 (Multi-task++): "from 4 to 8 attention heads, and double the
    # size of all the non-constrained layers". bagbc's reading: PointNet, token (embedding) and head
    # widths doubled; the Transformer MLP kept at 1024 and heads at 32 wide (8 x 32 = 256 per
    # attention, as the baseline's 4 x 32 = 128 doubled). No head dropout: that is the ensemble
    # paper's, and the super-convergence paper does not mention it. 14,461,197 parameters at
    # state 38, action 13, C = 3 against the paper's 15,115,303 (see `bagbc info --preset large`).
    "large": dict(pn_hidden=512, embed_dim=512, heads=8, head_dim=32, mlp_dim=1024, head_hidden=512),
    # Sized for CPU runs on a 2-core machine.
    # bagbc's own, not a paper's: dropout on the attention probabilities only, and head dropout
    # (pinned: the shipped results/ policies and the demo's figures were trained with exactly this).
    "small": dict(pn_hidden=64, embed_dim=64, heads=2, head_dim=32, mlp_dim=128, blocks=2, head_hidden=128,
                  head_dropout=0.15, xyz_scale=10.0, attn_out_dropout=0.0),
    # ManiSkill3's state BC baseline (examples/baselines/bc/bc.py, its Actor): ManiSkill3's state
    # vector -> 256 -> 256 -> action, ReLU between, a linear output (no tanh), torch.nn.Linear's
    # default initialisation. Reads ManiSkill3 states (bagbc convert --obs.mode state).
    "state-mlp": dict(family="mlp", mlp_hidden=(256, 256)),
    # (state_input and loss are training choices: the training presets set them; see train/config.py)
}


def preset(name: str, **fields) -> ModelConfig:
    from bagbc.errors import UserError

    if name not in PRESETS:
        raise UserError(f"unknown model preset '{name}'; choose from {', '.join(PRESETS)}")
    cfg = ModelConfig(**{**PRESETS[name], **fields})
    if cfg.family not in FAMILY_OBS_MODES:
        raise UserError(f"unknown model family '{cfg.family}'; choose from {', '.join(FAMILY_OBS_MODES)}")
    if cfg.family == "mlp" and (not cfg.mlp_hidden or min(cfg.mlp_hidden) < 1):
        raise UserError("--model.mlp-hidden needs one or more widths, each at least 1")
    return cfg
