"""progvlm.cloud.vlm: VLM backends behind one interface, chosen by name.

``offline`` (default, deterministic), ``litellm:<model>``, ``replay:<file>``; :class:`FaultyVLM` wraps any of them.
Backends import lazily: the offline path never imports litellm.
"""

from progvlm.cloud.vlm.base import VLM, ToolCall, VLMResponse, prompt_hash
from progvlm.cloud.vlm.registry import VLMS, make_vlm

__all__ = ["VLM", "VLMS", "ToolCall", "VLMResponse", "make_vlm", "prompt_hash"]
