"""Tokenizers and the action-language decoding constraint of the ``erra_coarse`` planner.

* :func:`build_tiny_tokenizer`: the offline tokenizer of ``backbone=tiny``: WordPiece over the
  action-language words, the dataset's instruction words and the paper's synonym lists, plus every
  single character (as word start and ``##`` continuation), so an unseen ASCII word becomes characters
  instead of ``<unk>``. Lower-cased, accents stripped (NFKD). Special ids follow T5: pad 0, eos 1, unk 2.
  It needs no download; it is saved with the policy (``tokenizer/``) and reloaded from there.
* :func:`canonical_text`: maps decoded text back onto the grammar's spelling (the tiny tokenizer
  lower-cases, so "open the drawer" -> "Open the drawer"); text that is not a step is kept as decoded.
* :class:`GrammarConstraint`: a token trie over ``all_steps()`` for ``prefix_allowed_tokens_fn``, so that
  constrained decoding can only emit a valid step (``next_step``) or a valid plan "s1; s2; ...; Done"
  (``infer_all``), always closed with eos within the token budget.
"""

from __future__ import annotations

import string
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

from erra_hub.core.language import (
    DONE,
    PLAN_SEPARATOR,
    TEMPLATES,
    UNSEEN_NOUNS,
    UNSEEN_VERBS,
    all_steps,
    join_plan,
    split_plan,
)

PAD_TOKEN, EOS_TOKEN, UNK_TOKEN = "<pad>", "</s>", "<unk>"
_CHARS = string.ascii_lowercase + string.digits
_PUNCTUATION = string.punctuation


def _base_words() -> list[str]:
    """Words every tiny vocabulary holds: the grammar, its slot names, the paper's synonyms, templates."""
    texts = [*all_steps(), *TEMPLATES.values(), "please could you put all the round objects into the box"]
    for table in (UNSEEN_VERBS, UNSEEN_NOUNS):
        for word, replacements in table.items():
            texts.extend([word, *replacements])
    return texts


def build_tiny_tokenizer(instructions: Iterable[str] = ()):
    """Builds the offline WordPiece tokenizer (a ``transformers.PreTrainedTokenizerFast``).

    Args:
        instructions: extra texts whose words join the vocabulary (e.g. the dataset's instructions).

    Returns:
        A tokenizer with pad id 0, eos id 1, unk id 2 that appends eos when ``add_special_tokens=True``.
    """
    from tokenizers import Tokenizer, decoders, models, normalizers, pre_tokenizers, processors
    from transformers import PreTrainedTokenizerFast

    normalizer = normalizers.Sequence(
        [normalizers.NFKD(), normalizers.StripAccents(), normalizers.Lowercase()]
    )
    pre_tokenizer = pre_tokenizers.BertPreTokenizer()  # whitespace, and every punctuation mark on its own
    words: dict[str, None] = {}
    for text in [*_base_words(), *instructions]:
        for word, _ in pre_tokenizer.pre_tokenize_str(normalizer.normalize_str(text)):
            words[word] = None
    pieces = [*_CHARS, *_PUNCTUATION, *(f"##{c}" for c in _CHARS)]
    vocab: dict[str, int] = {}
    for token in [PAD_TOKEN, EOS_TOKEN, UNK_TOKEN, *sorted(words), *pieces]:
        vocab.setdefault(token, len(vocab))

    backend = Tokenizer(models.WordPiece(vocab=vocab, unk_token=UNK_TOKEN, max_input_chars_per_word=64))
    backend.normalizer = normalizer
    backend.pre_tokenizer = pre_tokenizer
    backend.decoder = decoders.WordPiece(prefix="##", cleanup=True)
    backend.post_processor = processors.TemplateProcessing(
        single=f"$A {EOS_TOKEN}", pair=f"$A {EOS_TOKEN} $B {EOS_TOKEN}", special_tokens=[(EOS_TOKEN, 1)]
    )
    return PreTrainedTokenizerFast(
        tokenizer_object=backend, pad_token=PAD_TOKEN, eos_token=EOS_TOKEN, unk_token=UNK_TOKEN
    )


_CANONICAL = {s.lower(): s for s in all_steps()}


def canonical_step(text: str) -> str:
    """One decoded step in the grammar's spelling, or the cleaned text if it is not a valid step."""
    cleaned = " ".join(text.strip().rstrip(".").split())
    return _CANONICAL.get(cleaned.lower(), cleaned)


def canonical_text(text: str, plan_mode: str) -> str:
    """Decoded model output in the grammar's spelling: a step (``next_step``) or a "; "-joined plan."""
    if plan_mode == "next_step" and ";" not in text:
        return canonical_step(text)
    return join_plan([canonical_step(s) for s in split_plan(text)])


@dataclass
class _Node:
    children: dict[int, _Node] = field(default_factory=dict)
    step: str | None = None  # set where a whole step ends


@dataclass
class GrammarConstraint:
    """Allowed next tokens under the action-language grammar (for ``prefix_allowed_tokens_fn``).

    Args:
        tokenizer: the policy's tokenizer (steps are tokenized as they are in the labels).
        plan_mode: ``next_step`` (one step, then eos) or ``infer_all`` (steps joined by "; ", ending in Done).
        max_new_tokens: the generation budget; a plan is steered to "; Done" before it runs out.
        decoder_start_token_id: the id generation starts from (dropped before matching).
    """

    tokenizer: object
    plan_mode: str
    max_new_tokens: int
    decoder_start_token_id: int

    def __post_init__(self) -> None:
        self.eos = self.tokenizer.eos_token_id
        self.root = _Node()
        self.step_ids = {s: self._ids(s) for s in all_steps()}
        for s, ids in self.step_ids.items():
            node = self.root
            for t in ids:
                node = node.children.setdefault(t, _Node())
            node.step = s
        for s, ids in self.step_ids.items():
            if any(o != s and ids == oi[: len(ids)] for o, oi in self.step_ids.items()):
                raise ValueError(f"step {s!r} tokenizes to a prefix of another step; the grammar needs a fix")
        self.done_ids = self.step_ids[DONE]
        self.longest = max(len(ids) for ids in self.step_ids.values())
        self.sep: list[int] = []
        if self.plan_mode == "infer_all":
            self.sep = self._separator_ids()
        if self.max_new_tokens < self.longest + 1:
            raise ValueError(
                f"max_target_tokens={self.max_new_tokens} is shorter than the longest step "
                f"({self.longest} tokens + eos); raise max_target_tokens"
            )

    def _ids(self, text: str) -> list[int]:
        return list(self.tokenizer(text, add_special_tokens=False)["input_ids"])

    def _separator_ids(self) -> list[int]:
        """Tokens of "; " between steps, checked to be context-free for every pair of steps."""
        a, b = all_steps()[0], all_steps()[1]
        joined = self._ids(join_plan([a, b]))
        sep = joined[len(self.step_ids[a]) : len(joined) - len(self.step_ids[b])]
        for x in all_steps():
            for y in all_steps():
                if self._ids(join_plan([x, y])) != self.step_ids[x] + sep + self.step_ids[y]:
                    raise ValueError(
                        "constrained infer_all decoding needs steps to tokenize the same inside a plan as "
                        f"alone; this tokenizer does not for {join_plan([x, y])!r}. Use "
                        "constrained_decoding=false for this backbone."
                    )
        if not sep:
            raise ValueError(f"the tokenizer gives no tokens for the plan separator {PLAN_SEPARATOR!r}")
        return sep

    def allowed(self, batch_id: int, prefix: Sequence[int]) -> list[int]:
        """Token ids that may follow ``prefix`` (a 1-D tensor or list starting with the decoder start id)."""
        ids = [int(t) for t in prefix]
        if ids and ids[0] == self.decoder_start_token_id:
            ids = ids[1:]
        if self.eos in ids:  # finished: generate pads eos rows, anything is fine
            return [self.eos]
        if self.plan_mode == "next_step":
            node = self._walk(self.root, ids)
            if node is None:
                return [self.eos]
            return list(node.children) + ([self.eos] if node.step is not None else [])
        return self._allowed_in_plan(ids)

    def _walk(self, node: _Node | None, ids: Sequence[int]) -> _Node | None:
        for t in ids:
            if node is None:
                return None
            node = node.children.get(t)
        return node

    def _allowed_in_plan(self, ids: list[int]) -> list[int]:
        """Plans: (step sep)* Done eos. Steps are matched greedily from the left, like the trie."""
        pos, node, last_step = 0, self.root, None
        while pos < len(ids):
            if node is self.root and last_step is not None:  # between steps: expect the separator
                want = self.sep
                got = ids[pos : pos + len(want)]
                if got != want[: len(got)]:
                    return [self.eos]
                if len(got) < len(want):
                    return [want[len(got)]]
                pos += len(want)
                last_step = None
                continue
            node = node.children.get(ids[pos]) if node is not None else None
            if node is None:
                return [self.eos]
            pos += 1
            if node.step is not None and not node.children:
                last_step, node = node.step, self.root
        if last_step == DONE:
            return [self.eos]
        if last_step is not None:  # a step just ended: the separator follows
            return [self.sep[0]]
        remaining = self.max_new_tokens - len(ids)
        if node is self.root:
            # Starting a step: leave room for this step, "; Done" and eos, else only Done fits.
            reserve = len(self.sep) + len(self.done_ids) + 1
            if remaining >= self.longest + reserve:
                return list(node.children)
            return [self.done_ids[0]]
        children = list(node.children)
        return children + ([self.eos] if node.step == DONE else [])
