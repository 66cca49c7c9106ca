"""Reference attention (Zero123++ "reference-only") as diffusers attention processors.

The condition image's latent runs through the UNet in **write** mode: every self-attention
(``attn1``) processor stores its input hidden states. The denoising pass then runs in **read**
mode: each ``attn1`` concatenates the stored states of the same layer to its keys and values.
The state travels per call in ``cross_attention_kwargs={REFERENCE_KWARG: ReferenceState(...)}``;
without it the processors defer to the wrapped processor unchanged (a no-op).

Only ``attn1`` processors are replaced; cross-attention (``attn2``) keeps its processor. Any later
``set_attn_processor`` (an xformers or SDPA switch) drops the reference processors;
:func:`ensure_reference_attention` re-wraps whatever is installed, and the
:class:`~bagtrain.models.reference_unet.ReferenceUNet` calls it before every referenced forward.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import torch
from diffusers.models.attention_processor import AttnProcessor2_0

log = logging.getLogger(__name__)

#: The ``cross_attention_kwargs`` key carrying a :class:`ReferenceState`.
REFERENCE_KWARG = "bag_reference"
MODES = ("write", "read")


@dataclass(frozen=True)
class ReferenceState:
    """Per-call reference-attention state: the mode and the per-layer store it writes or reads.

    store maps an ``attn1`` processor name to its stored hidden states ``(B, N_ref, C)``.
    """

    mode: str
    store: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"reference mode must be one of {MODES}, got {self.mode!r}")


class ReferenceAttnProcessor:
    """Self-attention processor adding reference keys/values; wraps the processor it replaced.

    name: the processor's key in ``unet.attn_processors`` (its slot in the store).
    inner: the processor doing the attention (default: PyTorch SDPA).
    """

    def __init__(self, name: str, inner=None) -> None:
        self.name = name
        self.inner = inner if inner is not None else AttnProcessor2_0()

    def __call__(self, attn, hidden_states: torch.Tensor, encoder_hidden_states=None, attention_mask=None,
                 temb=None, bag_reference: ReferenceState | None = None, **kwargs) -> torch.Tensor:
        if encoder_hidden_states is not None:
            raise ValueError(f"{self.name}: reference attention belongs on self-attention (attn1) only")
        if bag_reference is not None:
            if bag_reference.mode == "write":
                bag_reference.store[self.name] = hidden_states
            else:
                ref = bag_reference.store.get(self.name)
                if ref is None:
                    raise KeyError(f"reference store has no entry for {self.name}: run the write pass first")
                if ref.shape[0] != hidden_states.shape[0]:
                    raise ValueError(f"{self.name}: reference batch {ref.shape[0]} != batch {hidden_states.shape[0]}")
                encoder_hidden_states = torch.cat([hidden_states, ref.to(hidden_states.dtype)], dim=1)
        return self.inner(attn, hidden_states, encoder_hidden_states, attention_mask, temb, **kwargs)


class _UnusedKwargFilter(logging.Filter):
    """Drops diffusers' per-call warning that ``attn2`` processors ignore the reference kwarg."""

    def filter(self, record: logging.LogRecord) -> bool:
        return not (REFERENCE_KWARG in record.getMessage() and "are not expected by" in record.getMessage())


def _quiet_cross_attention_warning() -> None:
    logger = logging.getLogger("diffusers.models.attention_processor")
    if not any(isinstance(f, _UnusedKwargFilter) for f in logger.filters):
        logger.addFilter(_UnusedKwargFilter())


def _is_self_attention(name: str) -> bool:
    return name.endswith("attn1.processor")


def install_reference_attention(unet) -> int:
    """Wrap every ``attn1`` processor of ``unet`` in a :class:`ReferenceAttnProcessor`.

    ``attn2`` (cross-attention) processors are passed back unchanged. Idempotent. Returns the
    number of reference processors installed.
    """
    procs = unet.attn_processors
    new, count = {}, 0
    for name, proc in procs.items():
        if _is_self_attention(name):
            count += 1
            new[name] = proc if isinstance(proc, ReferenceAttnProcessor) else ReferenceAttnProcessor(name, proc)
        else:
            new[name] = proc
    if count == 0:
        raise ValueError("the UNet has no self-attention (attn1) layers to add reference attention to")
    unet.set_attn_processor(new)
    _quiet_cross_attention_warning()
    return count


def self_attention_modules(unet) -> list:
    """The ``attn1`` Attention modules of ``unet`` (whose ``processor`` attribute the guard checks)."""
    from diffusers.models.attention_processor import Attention

    return [m for n, m in unet.named_modules() if isinstance(m, Attention) and n.endswith("attn1")]


def ensure_reference_attention(unet, modules: list | None = None) -> None:
    """Re-install reference attention if something replaced it (e.g. an xformers switch), with a warning.

    modules: the UNet's :func:`self_attention_modules` (cached by the caller: a cheap check per forward).
    """
    modules = self_attention_modules(unet) if modules is None else modules
    missing = sum(not isinstance(m.processor, ReferenceAttnProcessor) for m in modules)
    if missing:
        log.warning("%d attn1 processors were replaced after reference attention was installed "
                    "(e.g. by set_attn_processor); re-wrapping them", missing)
        install_reference_attention(unet)
