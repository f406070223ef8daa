"""PyTorch feature extractors for SB3 policies: the paper's dispatching (MADS) and routing (MAPF) networks.

Use them through ``policy_kwargs``::

    MaskablePPO("MultiInputPolicy", env, policy_kwargs=dict(
        features_extractor_class=MadsExtractor, features_extractor_kwargs=dict(embed_dim=128)))
"""

from sb3_flatland.nets.common import ACTIVATIONS, InvalidNetConfigError, get_activation, masked_mean, mlp
from sb3_flatland.nets.mads import MadsExtractor
from sb3_flatland.nets.mapf import MapfExtractor
from sb3_flatland.nets.tree_lstm import TreeLSTMExtractor

__all__ = [
    "ACTIVATIONS",
    "InvalidNetConfigError",
    "MadsExtractor",
    "MapfExtractor",
    "TreeLSTMExtractor",
    "get_activation",
    "masked_mean",
    "mlp",
]
