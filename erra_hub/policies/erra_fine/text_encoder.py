"""L_e: a learned embedding of the action language, owned and saved by the ``erra_fine`` policy.

A word-level tokeniser over the grammar's vocabulary (stored in the policy config) and a small
encoder: word embedding + learned position embedding, masked mean-pool, 2-layer MLP. Word order
is kept by the position embeddings, so "Place the can into the drawer" and "Grasp the can" differ
in more than one word's contribution. This replaces the authors' normalised sum of token ids.
"""

from __future__ import annotations

import re
from collections.abc import Sequence

import torch
from torch import Tensor, nn

from erra_hub.core.language import DONE, parse_step

_WORD_RE = re.compile(r"[a-z]+")


def words(text: str) -> list[str]:
    """Lower-cased words of a step, punctuation dropped: ``"Grasp the can."`` -> ``[grasp, the, can]``."""
    return _WORD_RE.findall(text.lower())


class ActionLanguageTokenizer:
    """Maps action-language steps to fixed-length word ids (0 = ``<pad>``, 1 = ``<unk>``).

    Args:
        vocab: ``[<pad>, <unk>, *words]`` (``ErraFineConfig.vocab``).
        max_tokens: output length; longer texts raise ``ValueError``.
        strict: if True, text that ``parse_step`` rejects (not in the grammar) and ``"Done"`` raise
            ``ValueError``; if False, unknown words map to ``<unk>`` (documented fallback).
    """

    def __init__(self, vocab: Sequence[str], max_tokens: int, strict: bool = True):
        self.vocab = list(vocab)
        self.index = {w: i for i, w in enumerate(self.vocab)}
        self.max_tokens = max_tokens
        self.strict = strict

    def check(self, text: str) -> None:
        """Raises ``ValueError`` if ``text`` is not an executable action-language step."""
        if not isinstance(text, str):
            raise ValueError(f"action language must be str, got {type(text).__name__}: {text!r}")
        if self.strict:
            step = parse_step(text)  # ValueError naming the text and the valid steps
            if step.text == DONE:
                raise ValueError(f"{text!r} ends the task; it has no motor skill for erra_fine to execute")
        if not words(text):
            raise ValueError(f"empty action language: {text!r}")

    def encode_one(self, text: str) -> list[int]:
        self.check(text)
        ids = [self.index.get(w, 1) for w in words(text)]
        if len(ids) > self.max_tokens:
            raise ValueError(
                f"{text!r} has {len(ids)} words, more than max_language_tokens={self.max_tokens}"
            )
        return ids + [0] * (self.max_tokens - len(ids))

    def __call__(self, texts: Sequence[str] | str) -> Tensor:
        """Returns word ids of shape (B, max_tokens), int64."""
        if isinstance(texts, str):
            texts = [texts]
        return torch.tensor([self.encode_one(t) for t in texts], dtype=torch.long).reshape(
            -1, self.max_tokens
        )


class ActionLanguageEncoder(nn.Module):
    """Word ids (B, L) int64 -> L_e (B, language_dim)."""

    def __init__(self, vocab_size: int, max_tokens: int, embedding_dim: int, out_dim: int):
        super().__init__()
        self.word = nn.Embedding(vocab_size, embedding_dim, padding_idx=0)
        self.position = nn.Embedding(max_tokens, embedding_dim)
        self.mlp = nn.Sequential(
            nn.Linear(embedding_dim, out_dim), nn.ReLU(), nn.Linear(out_dim, out_dim), nn.ReLU()
        )

    def forward(self, ids: Tensor) -> Tensor:
        mask = (ids != 0).unsqueeze(-1).float()  # (B, L, 1)
        pos = torch.arange(ids.shape[1], device=ids.device)
        tokens = (self.word(ids) + self.position(pos)) * mask
        pooled = tokens.sum(1) / mask.sum(1).clamp(min=1.0)
        return self.mlp(pooled)
