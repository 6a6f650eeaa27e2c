"""The one list of localization methods: what each is called, what it looks at, how it
ranks the database.

Every place that names methods reads this registry: the pipeline config (which names a
hybrid may fuse), the search stage (how to get each method's lists), the report (which
methods are single) and the zoo localizer (the names of its candidate lists), so a
method is spelt the same everywhere.

Single methods (thesis Chapter 3):

- ``ld_netvlad``: NetVLAD on RGB (LD-VL, Section 3.4), searched over its descriptor store;
- ``sd_netvlad``: the same network on colour-coded segmentations (SD-VL);
- ``sd_handcrafted``: the class-ratio pyramid of Eq. 3.1 on the segmentations;
- ``ld_keypoint``: SIFT/ORB vote counting (LD-VL_SURF, Section 3.3.1), no descriptor;
- ``hybrid_fl``: FusionNet on [SD || LD] (Hybrid-VL_FL, Section 3.5.2), a descriptor.

Decision-level hybrids (Hybrid-VL_DL, Eq. 3.6, Section 3.5.1) fuse the lists of two
single methods; the pipeline names them in ``hybrid.pairs`` (``hybrid_dl`` by default).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

Looks = Literal["rgb", "segmentation", "both"]
Ranking = Literal["store", "handcrafted", "keypoint", "fusion_net"]


@dataclass(frozen=True)
class Method:
    """A single localization method.

    Attributes:
        name: the name used in configs, reports and the zoo.
        looks: what it is computed from: the photograph, its segmentation, or both.
        ranking: how its database lists are made: nearest neighbours in a descriptor
            store of the pipeline (``store``: the LD or SD NetVLAD store), Eq. 3.1 on
            the masks (``handcrafted``), keypoint votes (``keypoint``), or nearest
            neighbours of the fusion network's descriptors (``fusion_net``).
        store: the descriptor store it reads (``ld`` | ``sd``) for ``ranking="store"``.
        thesis: where the thesis defines it.
    """

    name: str
    looks: Looks
    ranking: Ranking
    thesis: str
    store: str | None = None

    @property
    def has_descriptor(self) -> bool:
        """True when the method ranks by nearest neighbours of a descriptor."""
        return self.ranking != "keypoint"


METHODS: dict[str, Method] = {
    m.name: m
    for m in (
        Method("ld_netvlad", "rgb", "store", "LD-VL, Section 3.4", store="ld"),
        Method("sd_netvlad", "segmentation", "store", "SD-VL, Section 3.4", store="sd"),
        Method("sd_handcrafted", "segmentation", "handcrafted", "SD-VL, Eq. 3.1"),
        Method("ld_keypoint", "rgb", "keypoint", "LD-VL_SURF, Section 3.3.1"),
        Method("hybrid_fl", "both", "fusion_net", "Hybrid-VL_FL, Section 3.5.2"),
    )
}
SINGLE_METHODS: tuple[str, ...] = tuple(METHODS)
DESCRIPTOR_METHODS: tuple[str, ...] = tuple(n for n, m in METHODS.items() if m.has_descriptor)

#: The decision-level hybrid of the pipeline's default config and of the zoo localizer.
DEFAULT_HYBRID = "hybrid_dl"

#: The zoo localizer's three lists by their registry names: its LD and SD models are the
#: two NetVLAD methods, its fused list the Eq. 3.6 hybrid or the fusion network.
LOCALIZER_LISTS = {"ld": "ld_netvlad", "sd": "sd_netvlad"}


def localizer_fused_name(feature_level: bool, rule: str = "eq3.6") -> str:
    """The registry name of a localizer's fused list: ``hybrid_fl`` for the fusion
    network, ``hybrid_adaptive`` for the query-adaptive rule, else the decision-level
    hybrid ``hybrid_dl`` (Eq. 3.6)."""
    if feature_level:
        return "hybrid_fl"
    return "hybrid_adaptive" if rule == "adaptive" else DEFAULT_HYBRID
