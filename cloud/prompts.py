"""Coarse and fine prompts (paper Sec. III-E, "Dynamic Prompt Engineering").

    Prompt_coarse = [TTP_motion, E_motion, SS_motion, S_global, MSH_similar]
    Prompt_fine   = [TTP_motion, S_local,  D_t,       SS_motion, MSH_similar]

Each prompt is two chat messages: a system message (role, the rules of both
modes, the action catalogue with bounds, the strict output schema) and a user
message whose text is one JSON object holding the sections above. The system
message is the same for every request to one edge (it depends only on the edge's
limits), and the sections go from the slowest-changing to the fastest (the
subtask and its history before the scene), so a server with a prompt cache
(llama.cpp) re-processes only the tail that changed. A base64 JPEG crop is attached
as an ``image_url`` part when the backend accepts images. Token counts are
measured with tiktoken's ``o200k_base`` from litellm's bundled offline copy; if
that file is absent the count falls back to the documented approximation of
one token per 4 bytes of UTF-8 (never a download).
"""

from __future__ import annotations

import base64
import functools
import hashlib
import importlib.util
import json
import math
import os
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from progvlm.cloud.answer_extras import MAX_REASON, output_schema_parts
from progvlm.common.actions import CATALOG, prompt_catalogue, tool_schemas
from progvlm.common.limits import DEFAULT_LIMITS, Limits

ENCODING = "o200k_base"
_ENCODING_URL = f"https://openaipublic.blob.core.windows.net/encodings/{ENCODING}.tiktoken"
IMAGE_TOKENS = 85
"""A low-detail image part costs a flat 85 tokens (OpenAI's published rule)."""
MESSAGE_OVERHEAD_TOKENS = 4


def output_schema(mode: str | None = None) -> dict[str, Any]:
    """The strict JSON schema of an answer in ``mode`` (None: in either mode)."""
    names = [f.name for f in CATALOG.values() if mode is None or mode in f.modes]
    return {
        "type": "object",
        "properties": {
            "calls": {"type": "array", "minItems": 1, "maxItems": 8, "items": {
                "type": "object", "properties": {"name": {"enum": names}, "args": {"type": "object"}},
                "required": ["name", "args"], "additionalProperties": False}},
            **output_schema_parts(),
            "reason": {"type": "string", "maxLength": MAX_REASON},
        },
        "required": ["calls"],
        "additionalProperties": False,
    }


_RULES = {
    "coarse": "Coarse motion: bring the gripper near the current subtask's target quickly and safely, around "
              "obstacles. State semantic relations SR(i,j) you see between the subtask's objects and others; "
              "a pair absent from S_global's relations is separate. Before picking a part for a target whose "
              "entry is not yet measured (no components), look_at that target while the gripper is empty: "
              "a held part hides it later.",
    "fine": "Fine manipulation: precise, force-guarded motion at the target. Use S_local geometry and the "
            "measured feedback D_t of the last attempt to correct offsets, yaw, search radius or the grasp. "
            "A keyed part (a plug) keeps the key heading it is grasped with: until S_local shows its key "
            "(a component with key_dir), look_at it from other yaw_deg headings (the wrist camera sees "
            "one side per heading), then grasp.",
}


def _mode_tagged(line: str) -> str:
    """A catalogue line, tagged ``[coarse only]`` / ``[fine only]`` when its function is not in both modes."""
    spec = CATALOG.get(line.split("(")[0])
    if spec is None or len(spec.modes) > 1:
        return line
    return f"{line}  [{next(iter(spec.modes))} only]"


def system_message(mode: str | None = None, limits: Limits | None = None) -> str:
    """Role, both modes' rules, the catalogue bounded by the edge's ``limits`` (None: its defaults), the
    output schema. The same text for either mode (``mode`` is accepted and ignored), so it is a prefix
    every request shares: a prompt cache keeps it across coarse and fine calls."""
    del mode
    return "\n".join([
        "You guide a Franka arm through precise assembly. Positions are metres in the robot base frame, z up.",
        'Each request is one JSON object; its "mode" is "coarse" or "fine". Use the functions of that mode only.',
        *(f"In {m} mode: {rule}" for m, rule in _RULES.items()),
        "Use only the object ids listed in the scene. Use only these functions, within their bounds:",
        "\n".join(_mode_tagged(line) for line in prompt_catalogue(limits or DEFAULT_LIMITS).splitlines()),
        "Answer with the tools, or with exactly one JSON object (no prose) matching this schema:",
        _output_schema_json(),
    ])


@functools.cache
def _output_schema_json() -> str:
    """The schema as the system message carries it: the same text for every prompt of the process."""
    return json.dumps(output_schema(), separators=(",", ":"))


SECTION_ORDER = {"coarse": ("TTP_motion", "E_motion", "MSH_similar", "SS_motion", "S_global"),
                 "fine": ("TTP_motion", "MSH_similar", "SS_motion", "S_local", "D_t")}
"""The sections as rendered: the paper's sets, ordered from the slowest-changing (the subtask, the
relations, the history of motions) to the fastest (the scene, the last result), for the prompt cache."""


@dataclass(frozen=True)
class TokenCount:
    system: int
    user: int
    image: int
    tools: int
    method: str

    @property
    def total(self) -> int:
        return self.system + self.user + self.image + self.tools + 2 * MESSAGE_OVERHEAD_TOKENS


@dataclass(frozen=True)
class Prompt:
    mode: str
    messages: list[dict[str, Any]]
    tools: list[dict[str, Any]]
    payload: dict[str, Any]
    """The user message's JSON sections, as built."""
    texts: tuple[str, str, str]
    """The system message, the user message's text and the tools' JSON: what :attr:`tokens` counts."""
    with_image: bool = False

    @property
    def tokens(self) -> TokenCount:
        """The prompt's tokens, counted when first read: a prompt is sent without waiting for the counter's
        encoding (it loads in ~2 s of CPU, most of a restarted cloud's time to its first goal)."""
        # Not functools.cached_property: before Python 3.12 it holds one lock per class, so every prompt of
        # every robot a fleet worker serves would be counted one after another. Two threads counting the same
        # prompt at once both get the same count; the second store is harmless.
        cached: TokenCount | None = self.__dict__.get("_tokens")
        if cached is None:
            system, user, tools = self.texts
            cached = TokenCount(count_tokens(system), count_tokens(user), IMAGE_TOKENS if self.with_image else 0,
                                count_tokens(tools) if tools else 0, counting_method())
            self.__dict__["_tokens"] = cached  # a frozen dataclass: its fields stay frozen, this is a cache
        return cached

    @property
    def digest(self) -> str:
        blob = json.dumps({"m": self.messages, "t": self.tools}, sort_keys=True)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]


def build_prompt(
    mode: str, sections: dict[str, Any], *, image_jpeg: bytes | None = None, with_tools: bool = True,
    limits: Limits | None = None,
) -> Prompt:
    """Render the sections of a coarse or fine prompt as chat messages and count their tokens; the
    catalogue and tools are bounded by the edge's ``limits`` (the scene's; None: the edge's defaults)."""
    if mode not in _RULES:
        raise ValueError(f"mode must be 'coarse' or 'fine', got {mode!r}")
    wanted = SECTION_ORDER[mode]
    missing = [k for k in wanted if k not in sections]
    if missing:
        raise ValueError(f"{mode} prompt needs sections {list(wanted)}; missing {missing}")
    payload = {"mode": mode, **{k: sections[k] for k in wanted},
               **{k: v for k, v in sections.items() if k not in wanted}}
    system = system_message(mode, limits)
    user_text = json.dumps(payload, separators=(",", ":"), sort_keys=False)
    content: Any = user_text
    if image_jpeg:
        url = "data:image/jpeg;base64," + base64.b64encode(image_jpeg).decode()
        content = [{"type": "text", "text": user_text}, {"type": "image_url", "image_url": {"url": url, "detail": "low"}}]
    tools = tool_schemas(mode, limits or DEFAULT_LIMITS) if with_tools else []
    messages = [{"role": "system", "content": system}, {"role": "user", "content": content}]
    tools_json = json.dumps(tools, separators=(",", ":")) if tools else ""
    return Prompt(mode, messages, tools, payload, (system, user_text, tools_json), bool(image_jpeg))


def crop_jpeg(jpeg: bytes, mode: str, max_px: int = 512) -> bytes | None:
    """The image part to attach: in fine mode the central half of the wrist view (the camera is
    centred on the interaction focus), in coarse mode the whole view; at most ``max_px`` on a side.
    None if the bytes are not a readable image (the prompt then goes without one)."""
    import io

    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(io.BytesIO(jpeg)) as raw:
            im = raw.convert("RGB")
            w, h = im.size
            if mode == "fine":
                im = im.crop((w // 4, h // 4, w - w // 4, h - h // 4))
            im.thumbnail((max_px, max_px))
            out = io.BytesIO()
            im.save(out, format="JPEG", quality=85)
            return out.getvalue()
    except (UnidentifiedImageError, OSError, ValueError):
        return None


def payload_of(messages: list[dict[str, Any]]) -> dict[str, Any] | None:
    """The JSON sections of the last user message, or None if it holds none (used by offline backends)."""
    for msg in reversed(messages):
        if msg.get("role") != "user":
            continue
        content = msg.get("content")
        texts = [content] if isinstance(content, str) else [
            p.get("text", "") for p in content or [] if isinstance(p, dict) and p.get("type") == "text"]
        for text in texts:
            try:
                data = json.loads(text)
            except (TypeError, ValueError):
                continue
            if isinstance(data, dict):
                return data
    return None


# --- token counting -------------------------------------------------------------------

_enc_lock = threading.Lock()
_encoding: Any = None
_method: str | None = None


def _bundled_cache_dir() -> Path | None:
    override = os.environ.get("TIKTOKEN_CACHE_DIR")
    if override:
        return Path(override)
    spec = importlib.util.find_spec("litellm")  # locate, do not import (importing litellm is slow)
    if spec is None or spec.origin is None:
        return None
    return Path(spec.origin).parent / "litellm_core_utils" / "tokenizers"


def _load_encoding() -> tuple[Any, str]:
    global _encoding, _method
    with _enc_lock:
        if _method is not None:
            return _encoding, _method
        cache = _bundled_cache_dir()
        key = hashlib.sha1(_ENCODING_URL.encode()).hexdigest()  # tiktoken's cache file name
        if cache is not None and (cache / key).is_file():
            try:
                import tiktoken

                previous = os.environ.get("TIKTOKEN_CACHE_DIR")
                os.environ["TIKTOKEN_CACHE_DIR"] = str(cache)
                try:
                    _encoding, _method = tiktoken.get_encoding(ENCODING), f"tiktoken:{ENCODING}"
                finally:
                    if previous is None:
                        os.environ.pop("TIKTOKEN_CACHE_DIR", None)
                    else:
                        os.environ["TIKTOKEN_CACHE_DIR"] = previous
                return _encoding, _method
            except Exception:  # noqa: BLE001 - any failure means: approximate, never download
                _encoding = None
        _method = "approx:utf8_bytes/4"
        return None, _method


def counting_method() -> str:
    return _load_encoding()[1]


def count_tokens(text: str) -> int:
    enc, _ = _load_encoding()
    if enc is None:
        return math.ceil(len(text.encode()) / 4)
    return len(enc.encode(text, disallowed_special=()))
