"""ERRA's coarse-resolution planner (paper III-A) as a LeRobot policy.

(instruction Lambda, depth image I, tactile bit T) -> the next action-language step C.

* The instruction's word embeddings Lambda_e (T5's input embedding table), a learned tactile embedding
  T_e (``nn.Embedding(2, d_model)``) and the CLIP image embedding I_e (the pooled output of a CLIP vision
  tower projected to ``d_model``, as in the paper; or, with ``image_tokens=patches``, the class and patch
  tokens, each projected) form the T5 encoder input ``(Lambda_e, T_e, I_e, </s>)``.
* Soft prompts: ``peft`` prefix tuning with ``prefix_projection=True`` (the 2-layer MLP
  reparameterisation). For encoder-decoder models peft 0.22 injects the prefix as key/value states of
  the decoder's self-attention (the cross-attention cache is reset so cross-attention still reads the
  encoder output); the encoder sees no prefix. T5 and CLIP stay frozen unless ``train_backbone`` /
  ``train_image_encoder`` are set (the ``tiny`` recipe).
* ``backbone=minilm``: Lambda_e is not T5's word embedding but the frozen all-MiniLM-L6-v2's mean-pooled
  sentence embedding and last-layer token states of the instruction, each projected to ``d_model``
  (``language_projection``); the T5 is a small from-scratch fusion encoder-decoder that trains with the
  soft prompts, I_e and T_e. MiniLM's weights never change, so its states are cached per instruction
  (``language_model.FrozenLanguageEncoder``); in training, words can be masked first (``lm_word_dropout``).
* Loss: token cross-entropy on the label (``transformers`` T5 loss, mean over label tokens).
* Decoding: greedy (``generate``), optionally constrained to the action-language grammar.

Depth -> CLIP (``depth_input``): ``intensity`` (paper) clips metres to ``[depth_min_m, depth_max_m]`` and
maps them to ``(depth_max_m - d) / (depth_max_m - depth_min_m)`` in [0, 1] (nearer = brighter);
``heightmap`` back-projects the image to a top-down 1 cm heightmap of the workspace and maps heights
0..``heightmap_max_m`` to [0, 1]. Either is resized (bilinear, antialiased, no crop so the whole workspace
stays in view) to CLIP's square input size, repeated to 3 channels and normalised with CLIP's RGB mean/std.
"""

from __future__ import annotations

import builtins
import logging
import os
import tempfile
import warnings
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812
from lerobot.configs import PreTrainedConfig
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.utils.constants import OBS_STATE
from torch import Tensor, nn

from erra_hub.core.language import all_steps, split_plan
from erra_hub.policies.checks import check_depth_m, check_tactile
from erra_hub.policies.erra_coarse.configuration_erra_coarse import MINILM, TINY, ErraCoarseConfig
from erra_hub.policies.erra_coarse.tokenization_erra_coarse import (
    GrammarConstraint,
    build_tiny_tokenizer,
    canonical_text,
)
from erra_hub.policies.heightmap import HEIGHTMAP_UNIT_M, HeightmapProjector

T = TypeVar("T", bound="ErraCoarsePolicy")
logger = logging.getLogger(__name__)

TASK_KEY = "task"
# Sub-folders of a saved policy that let it be rebuilt without the Hub (config.json and
# model.safetensors are LeRobot's; the weights of T5 and CLIP are in model.safetensors).
TOKENIZER_DIR, T5_CONFIG_DIR, CLIP_CONFIG_DIR = "tokenizer", "t5", "clip_vision"
LANGUAGE_MODEL_DIR = "language_model"  # backbone=minilm: the frozen encoder's config and tokenizer
NETWORK_PREFIX = "model."  # ErraCoarsePolicy.model: the network's keys in model.safetensors
ASSET_PATTERNS = [f"{d}/*" for d in (TOKENIZER_DIR, T5_CONFIG_DIR, CLIP_CONFIG_DIR, LANGUAGE_MODEL_DIR)]
CLIP_MEAN = (0.48145466, 0.4578275, 0.40821073)  # transformers.utils.constants.OPENAI_CLIP_MEAN
CLIP_STD = (0.26862954, 0.26130258, 0.27577711)
_STEP_INDEX = {s: i for i, s in enumerate(all_steps())}
# Sanity bounds to catch a depth unit mismatch: no tabletop scene is all nearer than 2 cm, or farther
# than 50 m.


def _hub_error(kind: str, name: str, err: Exception) -> OSError:
    return OSError(
        f"could not load the {kind} {name!r} ({type(err).__name__}: {err}). It comes from the Hugging Face "
        f"Hub (or a local directory). Offline, use the random-init offline backbone: "
        f"--policy.backbone={TINY} --policy.image_encoder={TINY} (see ErraCoarseConfig)."
    )


def _load_tokenizer(config: ErraCoarseConfig, assets: Path | None, instructions: list[str]):
    from transformers import AutoTokenizer

    if assets is not None:
        return AutoTokenizer.from_pretrained(str(assets / TOKENIZER_DIR))
    if config.backbone == TINY:
        return build_tiny_tokenizer(instructions)
    if config.backbone == MINILM:  # the decoder writes steps only: the grammar's words suffice
        return build_tiny_tokenizer()
    try:
        return AutoTokenizer.from_pretrained(config.backbone)
    except Exception as e:  # noqa: BLE001 - any hub/IO failure gets the same actionable message
        raise _hub_error("T5 tokenizer", config.backbone, e) from e


def _load_t5(config: ErraCoarseConfig, assets: Path | None, tokenizer) -> nn.Module:
    from transformers import T5Config, T5ForConditionalGeneration

    if assets is not None:  # weights follow from model.safetensors
        return T5ForConditionalGeneration(T5Config.from_pretrained(str(assets / T5_CONFIG_DIR)))
    if config.backbone in (TINY, MINILM):
        t5_config = T5Config(
            vocab_size=len(tokenizer),
            d_model=config.tiny_d_model,
            d_kv=config.tiny_d_model // config.tiny_num_heads,
            d_ff=config.tiny_d_ff,
            num_layers=config.tiny_num_layers,
            num_decoder_layers=config.tiny_num_layers,
            num_heads=config.tiny_num_heads,
            feed_forward_proj="gated-gelu",  # as T5 v1.1 / lm-adapt
            tie_word_embeddings=True,  # original T5 style: the lm head rescales by d_model**-0.5
            dropout_rate=config.tiny_dropout,
            pad_token_id=tokenizer.pad_token_id,
            eos_token_id=tokenizer.eos_token_id,
            decoder_start_token_id=tokenizer.pad_token_id,
        )
        return T5ForConditionalGeneration(t5_config)
    try:
        return T5ForConditionalGeneration.from_pretrained(config.backbone)
    except Exception as e:  # noqa: BLE001
        raise _hub_error("T5 backbone", config.backbone, e) from e


class ConvStem(nn.Module):
    """A convolutional stem in place of a ViT's patch embedding (Xiao et al. 2021).

    ``log2(patch)`` 3x3 stride-2 convs (BatchNorm, ReLU; channels 16, 32, 64, ... capped at ``hidden``) and
    a 1x1 conv to ``hidden``: the same (B, hidden, S / patch, S / patch) grid as CLIP's patch conv.
    """

    def __init__(self, in_channels: int, hidden: int, patch: int):
        super().__init__()
        layers: list[nn.Module] = []
        c = in_channels
        for i in range(int(patch).bit_length() - 1):
            out = min(hidden, 16 * 2**i)
            layers += [nn.Conv2d(c, out, 3, stride=2, padding=1, bias=False), nn.BatchNorm2d(out), nn.ReLU()]
            c = out
        layers.append(nn.Conv2d(c, hidden, 1))
        self.layers = nn.Sequential(*layers)

    @property
    def weight(self) -> Tensor:  # CLIPVisionEmbeddings reads patch_embedding.weight.dtype
        return self.layers[-1].weight

    def forward(self, x: Tensor) -> Tensor:
        return self.layers(x)


def _load_language_model(config: ErraCoarseConfig, assets: Path | None) -> nn.Module | None:
    """``backbone=minilm``: the frozen encoder, from the installed package or a saved policy's folder."""
    if config.backbone != MINILM:
        return None
    from erra_hub.policies.erra_coarse.language_model import FrozenLanguageEncoder, load_minilm

    if assets is not None:  # weights follow from model.safetensors
        from transformers import AutoConfig, AutoModel, AutoTokenizer

        folder = assets / LANGUAGE_MODEL_DIR
        if not folder.is_dir():
            raise FileNotFoundError(f"{assets} has no {LANGUAGE_MODEL_DIR}/ folder for backbone='{MINILM}'")
        model = AutoModel.from_config(AutoConfig.from_pretrained(str(folder)))
        tokenizer = AutoTokenizer.from_pretrained(str(folder))
    else:
        model, tokenizer = load_minilm()
    return FrozenLanguageEncoder(model, tokenizer, config.max_instruction_tokens)


def _load_clip_vision(config: ErraCoarseConfig, assets: Path | None) -> nn.Module:
    model = _build_clip_vision(config, assets)
    if config.tiny_conv_stem:
        emb = model.vision_model.embeddings
        emb.patch_embedding = ConvStem(emb.config.num_channels, emb.embed_dim, emb.patch_size)
    return model


def _build_clip_vision(config: ErraCoarseConfig, assets: Path | None) -> nn.Module:
    from transformers import CLIPVisionConfig, CLIPVisionModel

    if assets is not None:
        return CLIPVisionModel(CLIPVisionConfig.from_pretrained(str(assets / CLIP_CONFIG_DIR)))
    if config.image_encoder == TINY:
        h = config.tiny_vision_hidden_size
        return CLIPVisionModel(
            CLIPVisionConfig(
                hidden_size=h,
                intermediate_size=2 * h,
                num_hidden_layers=config.tiny_vision_layers,
                num_attention_heads=max(1, h // 32),
                image_size=config.tiny_image_size,
                patch_size=config.tiny_patch_size,
                num_channels=3,
                attention_dropout=config.tiny_dropout,
            )
        )
    try:
        return CLIPVisionModel.from_pretrained(config.image_encoder)
    except Exception as e:  # noqa: BLE001
        raise _hub_error("CLIP image encoder", config.image_encoder, e) from e


def _dataset_instructions(dataset_meta: Any) -> list[str]:
    tasks = getattr(dataset_meta, "tasks", None)
    if tasks is None:
        return []
    return [str(t) for t in tasks.index]


class ErraCoarse(nn.Module):
    """The planner's network; :class:`ErraCoarsePolicy` wraps it for LeRobot (as ``ACT`` / ``ACTPolicy``).

    Submodules: ``t5`` (peft prefix-tuned T5), ``language_model`` + ``language_projection``
    (``backbone=minilm``), ``image_encoder`` + ``image_projection`` (CLIP vision tower -> I_e),
    ``tactile_embedding`` (T_e). Inputs here are already checked (``erra_hub.policies.checks``, the contract
    both policies share): depth float32 metres (B, 1, H, W), tactile float32 (B, 1) in {0, 1}.
    """

    def __init__(self, config: ErraCoarseConfig, assets: Path | None = None, instructions: list[str] = ()):
        """Builds the tokenizer and the modules, from a saved policy's ``assets`` folder if given."""
        super().__init__()
        from peft import PrefixTuningConfig, TaskType, get_peft_model

        self.config = config
        self.tokenizer = _load_tokenizer(config, assets, list(instructions))
        t5 = _load_t5(config, assets, self.tokenizer)
        d_model = t5.config.d_model
        prefix = PrefixTuningConfig(
            task_type=TaskType.SEQ_2_SEQ_LM,
            num_virtual_tokens=config.num_virtual_tokens,
            prefix_projection=True,  # Embedding -> Linear -> Tanh -> Linear: the paper's 2-layer MLP
            encoder_hidden_size=config.prefix_hidden_size,
            # peft would derive the key/value width from d_model; T5 v1.1 small (flan-t5-small, t5-small-lm-adapt)
            # has num_heads * d_kv = 384 != d_model = 512, so give the attention shape explicitly.
            num_layers=t5.config.num_decoder_layers,
            num_attention_heads=t5.config.num_heads,
            token_dim=t5.config.num_heads * t5.config.d_kv,
        )
        self.t5 = get_peft_model(t5, prefix)  # freezes every T5 weight, adds the trainable prompt encoder
        self.language_model = _load_language_model(config, assets)
        self.language_projection = (
            nn.Linear(self.language_model.hidden_size, d_model) if self.language_model is not None else None
        )
        self.image_encoder = _load_clip_vision(config, assets)
        self.image_projection = nn.Linear(self.image_encoder.config.hidden_size, d_model)
        self.tactile_embedding = nn.Embedding(2, d_model) if config.use_tactile else None
        self.heightmap = HeightmapProjector() if config.depth_input == "heightmap" else None
        self.height_projector = HeightmapProjector() if config.depth_input == "height" else None
        self.register_buffer("clip_mean", torch.tensor(CLIP_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("clip_std", torch.tensor(CLIP_STD).view(1, 3, 1, 1), persistent=False)

        # With a frozen pretrained language model, the T5 on top is a from-scratch fusion encoder-decoder.
        self.t5.get_base_model().requires_grad_(config.train_backbone or config.backbone == MINILM)
        self.image_encoder.requires_grad_(config.train_image_encoder)
        self._grammar: GrammarConstraint | None = None

    @property
    def device(self) -> torch.device:
        return self.image_projection.weight.device

    def loss(
        self, instructions: list[str], depth_m: Tensor, tactile: Tensor | None, targets: list[str]
    ) -> tuple[Tensor, Tensor, dict]:
        """(mean loss, per-sample loss (B,), teacher-forced accuracies) of the targets' tokens."""
        embeds, mask = self._encoder_inputs(instructions, depth_m, tactile)
        labels = self._tokenize_targets(targets)
        out = self.t5(inputs_embeds=embeds, attention_mask=mask, labels=labels)
        valid = labels != -100
        token_loss = F.cross_entropy(out.logits.transpose(1, 2), labels, ignore_index=-100, reduction="none")
        per_sample = (token_loss * valid).sum(1) / valid.sum(1).clamp(min=1)
        with torch.no_grad():
            hit = (out.logits.argmax(-1) == labels) | ~valid
            info = {
                "token_accuracy": float(hit[valid].float().mean()) if valid.any() else 0.0,
                "sequence_accuracy": float(hit.all(1).float().mean()),
            }
        return out.loss, per_sample, info

    def _depth_to_clip(self, depth_m: Tensor) -> Tensor:
        """(B, 1, H, W) metres -> (B, 3, S, S) CLIP-normalised pixels (see module docstring)."""
        if self.heightmap is not None:
            x = (self.heightmap(depth_m) * HEIGHTMAP_UNIT_M / self.config.heightmap_max_m).clamp(0.0, 1.0)
        else:
            # Crop first: the per-pixel maps below then touch only the crop (the same values).
            rows, cols = self._crop_window(*depth_m.shape[-2:])
            if self.config.depth_input == "height":
                x = (self._heights(depth_m, rows, cols) / self.config.heightmap_max_m).clamp(0.0, 1.0)
            else:
                lo, hi = self.config.depth_min_m, self.config.depth_max_m
                x = (hi - depth_m[..., rows, cols].clamp(lo, hi)) / (hi - lo)
        size = self.image_encoder.config.image_size
        x = F.interpolate(x, size=(size, size), mode="bilinear", antialias=True, align_corners=False)
        k = self.config.augment_shift_px
        if self.training and k > 0:  # random translation, one offset per image
            padded = F.pad(x, (k, k, k, k), mode="replicate")
            off = torch.randint(0, 2 * k + 1, (x.shape[0], 2)).tolist()
            x = torch.stack([padded[i, :, a : a + size, b : b + size] for i, (a, b) in enumerate(off)])
        return (x.expand(-1, 3, -1, -1) - self.clip_mean) / self.clip_std

    def _crop_window(self, h: int, w: int) -> tuple[slice, slice]:
        """The rows and columns of ``image_crop`` (top, left, height, width as fractions) in an h x w image."""
        if self.config.image_crop is None:
            return slice(None), slice(None)
        top, left, height, width = self.config.image_crop
        r0, c0 = round(top * h), round(left * w)
        return slice(r0, r0 + max(1, round(height * h))), slice(c0, c0 + max(1, round(width * w)))

    def _heights(self, depth_m: Tensor, rows: slice = slice(None), cols: slice = slice(None)) -> Tensor:
        """(B, 1, H, W) depth metres -> each pixel's height above the table in metres (nominal camera),
        of the pixels in ``rows`` x ``cols`` only."""
        ray_z = self.height_projector.rays(*depth_m.shape[-2:], depth_m.device)[2][rows, cols]
        return self.height_projector.cam2world[2, 3] + depth_m[..., rows, cols] * ray_z

    def _image_tokens(self, depth_m: Tensor) -> Tensor:
        """I_e: (B, 1, d_model) from CLIP's pooled output, or (B, 1 + patches, d_model) with ``image_tokens=patches``."""
        out = self.image_encoder(pixel_values=self._depth_to_clip(depth_m))
        if self.config.image_tokens == "pooled":
            return self.image_projection(out.pooler_output).unsqueeze(1)
        hidden = self.image_encoder.vision_model.post_layernorm(out.last_hidden_state)
        return self.image_projection(hidden)

    def _encoder_inputs(
        self, instructions: list[str], depth_m: Tensor, tactile: Tensor | None
    ) -> tuple[Tensor, Tensor]:
        """Embeds (Lambda_e, T_e, I_e, </s>) per sample, right-padded.

        Returns:
            inputs_embeds (B, L, d_model) and attention_mask (B, L), L = longest instruction + 2 or 3.
        """
        device = self.device
        words, lengths = self._language_tokens(instructions)  # (B, width, d), (B,)
        width = words.shape[1]
        embed = self.t5.get_input_embeddings()

        image = self._image_tokens(depth_m.to(device))  # (B, n_image, d)
        extra = [*image.unbind(1), embed(torch.full_like(lengths, self.tokenizer.eos_token_id))]
        if self.tactile_embedding is not None:
            extra.insert(0, self.tactile_embedding(tactile.to(device).view(-1).long()))  # (B, 1) bits
        # Scatter the per-sample tokens right after each instruction: position length + k holds extra[k].
        # One scatter of all of them (a torch.where per token cost a tenth of a training step with patches).
        b, d = words.shape[0], words.shape[-1]
        total = width + len(extra)
        pos = torch.arange(total, device=device).unsqueeze(0)  # (1, total)
        out = torch.cat([words, words.new_zeros(b, len(extra), d)], dim=1)
        out = out * (pos < lengths.unsqueeze(1)).unsqueeze(-1)
        at = lengths.unsqueeze(1) + torch.arange(len(extra), device=device)  # (B, n_extra)
        out = out.scatter(1, at.unsqueeze(-1).expand(-1, -1, d), torch.stack(extra, dim=1))
        mask = (pos < (lengths + len(extra)).unsqueeze(1)).long()
        return out, mask

    def _language_tokens(self, instructions: list[str]) -> tuple[Tensor, Tensor]:
        """Lambda_e: (B, width, d_model) instruction tokens, right-padded, and their (B,) lengths.

        ``tiny`` / T5: T5's input embeddings of the instruction's tokens. ``minilm``: the frozen MiniLM's
        mean-pooled sentence embedding and last-layer token states, each projected to ``d_model`` (in
        training, words are first masked with probability ``lm_word_dropout``).
        """
        device = self.device
        if self.language_model is not None:
            texts = instructions
            if self.training and self.config.lm_word_dropout > 0:
                from erra_hub.policies.erra_coarse.language_model import mask_words

                texts = [mask_words(t, self.config.lm_word_dropout) for t in instructions]
            states, lengths = self.language_model.encode(texts)
            return self.language_projection(states.to(device)), lengths.to(device)
        ids = self.tokenizer(instructions, add_special_tokens=False)["input_ids"]
        limit = self.config.max_instruction_tokens
        if any(len(x) > limit for x in ids):
            warnings.warn(
                f"instruction longer than max_instruction_tokens={limit} tokens; truncated", stacklevel=4
            )
            ids = [x[:limit] for x in ids]
        lengths = torch.tensor([len(x) for x in ids], device=device)
        width = max(1, int(lengths.max()))
        pad = self.tokenizer.pad_token_id
        padded = torch.tensor([x + [pad] * (width - len(x)) for x in ids], device=device)
        return self.t5.get_input_embeddings()(padded), lengths

    def _tokenize_targets(self, targets: list[str]) -> Tensor:
        limit = self.config.max_target_tokens
        ids = self.tokenizer(targets, add_special_tokens=True)["input_ids"]
        if any(len(x) > limit for x in ids):
            warnings.warn(f"label longer than max_target_tokens={limit} tokens; truncated", stacklevel=3)
            ids = [x[:limit] for x in ids]
        width = max(len(x) for x in ids)
        return torch.tensor([x + [-100] * (width - len(x)) for x in ids], device=self.device)

    def grammar(self) -> GrammarConstraint:
        if self._grammar is None:
            self._grammar = GrammarConstraint(
                tokenizer=self.tokenizer,
                plan_mode=self.config.plan_mode,
                max_new_tokens=self.config.max_target_tokens,
                decoder_start_token_id=self.t5.get_base_model().config.decoder_start_token_id,
            )
        return self._grammar

    def generate(
        self, instructions: list[str], depth_m: Tensor, tactile: Tensor | None, constrained: bool | None
    ) -> list[str]:
        constrained = self.config.constrained_decoding if constrained is None else constrained
        embeds, mask = self._encoder_inputs(instructions, depth_m, tactile)
        encoder_outputs = self.t5.get_base_model().get_encoder()(inputs_embeds=embeds, attention_mask=mask)
        ids = self.greedy_decode(encoder_outputs, mask, constrained)
        texts = self.tokenizer.batch_decode(ids, skip_special_tokens=True)
        return [canonical_text(t, self.config.plan_mode) for t in texts]

    @torch.inference_mode()
    def greedy_decode(self, encoder_outputs: Any, attention_mask: Tensor, constrained: bool) -> Tensor:
        """Greedy decoding with peft's soft prompts; the same tokens as ``self.t5.generate`` (tested).

        Does what ``PeftModelForSeq2SeqLM.generate`` does for prefix tuning (the prompt's key/value cache from
        ``get_prompt`` at the first step, then T5's own KV cache) without ``generate``'s per-call set-up,
        which costs more than the whole decision for the tiny model on CPU. With ``constrained``, tokens
        outside the action-language grammar get -inf before the argmax (``prefix_allowed_tokens_fn``'s rule).

        Args:
            encoder_outputs: the T5 encoder's output on (Lambda_e, T_e, I_e, </s>), (B, L, d_model).
            attention_mask: (B, L) encoder mask.
            constrained: restrict to the grammar.

        Returns:
            (B, n) generated ids (after the decoder start token), rows padded after their eos.
        """
        base = self.t5.get_base_model()
        b = attention_mask.shape[0]
        eos, pad = self.tokenizer.eos_token_id, self.tokenizer.pad_token_id
        grammar = self.grammar() if constrained else None
        tokens = torch.full((b, 1), base.config.decoder_start_token_id, dtype=torch.long, device=self.device)
        finished = torch.zeros(b, dtype=torch.bool, device=self.device)
        cache = self.t5.get_prompt(b)  # EncoderDecoderCache: the prefix in every decoder self-attention layer
        for _ in range(self.config.max_target_tokens):
            out = base(
                encoder_outputs=encoder_outputs,
                attention_mask=attention_mask,
                decoder_input_ids=tokens[:, -1:],
                past_key_values=cache,
                use_cache=True,
            )
            cache = out.past_key_values
            logits = out.logits[:, -1].float()
            if grammar is not None:
                allowed = torch.full_like(logits, float("-inf"))
                for i in range(b):
                    allowed[i, grammar.allowed(i, tokens[i].tolist())] = 0.0
                logits = logits + allowed
            nxt = torch.where(finished, torch.full_like(finished, pad, dtype=torch.long), logits.argmax(-1))
            tokens = torch.cat([tokens, nxt[:, None]], dim=1)
            finished |= nxt == eos
            if bool(finished.all()):
                break
        return tokens[:, 1:]


class ErraCoarsePolicy(PreTrainedPolicy):
    """The prompt-tuned T5 planner. See the module docstring for the architecture.

    Main entry points: ``forward(batch)`` (training loss, LeRobot batch), ``predict_next_step(instructions,
    depth, tactile)`` (raw inputs), ``generate_text(batch)`` / ``select_action(batch)`` (LeRobot batches).
    """

    config_class = ErraCoarseConfig
    name = "erra_coarse"

    def __init__(
        self,
        config: ErraCoarseConfig,
        dataset_stats: dict[str, dict[str, Tensor]] | None = None,
        dataset_meta: Any | None = None,
        assets_dir: str | Path | None = None,
        **kwargs: Any,
    ):
        """Builds the planner.

        Args:
            config: the policy config.
            dataset_stats: unused (the policy needs no statistics); accepted for ``make_policy``.
            dataset_meta: LeRobot dataset metadata; its instructions join the ``tiny`` tokenizer vocabulary.
            assets_dir: a saved policy's directory: rebuild tokenizer, T5 and CLIP from its ``tokenizer/``,
                ``t5/``, ``clip_vision/`` (no Hub access; the weights then come from ``model.safetensors``).
        """
        if not isinstance(config, ErraCoarseConfig):
            raise ValueError(
                f"ErraCoarsePolicy needs an ErraCoarseConfig, got {type(config).__name__} "
                f"(policy type {getattr(config, 'type', '?')!r})"
            )
        super().__init__(config)
        config.validate_features()
        if dataset_meta is not None and config.label_key not in getattr(dataset_meta, "features", {}):
            raise ValueError(
                f"plan_mode={config.plan_mode!r} trains on the string feature {config.label_key!r}, which the "
                f"dataset {getattr(dataset_meta, 'repo_id', '')!r} does not have"
            )
        assets = Path(assets_dir) if assets_dir is not None else None
        self.model = ErraCoarse(config, assets, _dataset_instructions(dataset_meta))
        self.to(config.device)

    @property
    def tokenizer(self):
        """The tokenizer of the planner's outputs (and, for ``tiny`` / T5, of its instructions)."""
        return self.model.tokenizer

    # ----------------------------------------------------------------------------- save / load

    def _save_pretrained(self, save_directory: Path, state_dict: dict[str, Tensor] | None = None) -> None:
        from erra_hub.digests import WEIGHTS_FILE, sort_safetensors_metadata

        super()._save_pretrained(save_directory, state_dict=state_dict)
        sort_safetensors_metadata(
            save_directory / WEIGHTS_FILE
        )  # the tied T5 embeddings: same weights, same bytes
        self.model.tokenizer.save_pretrained(str(save_directory / TOKENIZER_DIR))
        self.model.t5.get_base_model().config.to_json_file(
            str(_mkdir(save_directory / T5_CONFIG_DIR) / "config.json")
        )
        self.model.image_encoder.config.to_json_file(
            str(_mkdir(save_directory / CLIP_CONFIG_DIR) / "config.json")
        )
        if self.model.language_model is not None:  # its weights are in model.safetensors
            folder = _mkdir(save_directory / LANGUAGE_MODEL_DIR)
            self.model.language_model.model.config.to_json_file(str(folder / "config.json"))
            self.model.language_model.tokenizer.save_pretrained(str(folder))

    @classmethod
    def from_pretrained(
        cls: builtins.type[T],
        pretrained_name_or_path: str | Path,
        *,
        config: PreTrainedConfig | None = None,
        force_download: bool = False,
        resume_download: bool | None = None,
        proxies: dict | None = None,
        token: str | bool | None = None,
        cache_dir: str | Path | None = None,
        local_files_only: bool = False,
        revision: str | None = None,
        strict: bool = True,
        **kwargs: Any,
    ) -> T:
        """Loads a saved planner from a local directory or a Hub repo id (safetensors and JSON only).

        Raises ``ValueError`` if the checkpoint is another policy type.
        """
        hub_kwargs = dict(
            force_download=force_download,
            proxies=proxies,
            token=token,
            cache_dir=cache_dir,
            local_files_only=local_files_only,
            revision=revision,
        )
        if config is None:
            config = PreTrainedConfig.from_pretrained(
                pretrained_name_or_path, resume_download=resume_download, **hub_kwargs
            )
        if not isinstance(config, ErraCoarseConfig):
            raise ValueError(
                f"{str(pretrained_name_or_path)!r} holds a {getattr(config, 'type', type(config).__name__)!r} "
                f"policy checkpoint, not 'erra_coarse'; load it with that policy's class"
            )
        path = str(pretrained_name_or_path)
        if os.path.isdir(path):
            assets = Path(path)
        else:
            from huggingface_hub import snapshot_download

            assets = Path(snapshot_download(path, allow_patterns=ASSET_PATTERNS, **hub_kwargs))
        if not (assets / TOKENIZER_DIR).is_dir():
            raise FileNotFoundError(
                f"{path!r} has no {TOKENIZER_DIR}/ folder: not a checkpoint saved by ErraCoarsePolicy"
            )
        kwargs.pop("dataset_stats", None)
        kwargs.pop("dataset_meta", None)  # the vocabulary comes from the checkpoint, not the dataset
        return super().from_pretrained(
            pretrained_name_or_path,
            config=config,
            resume_download=resume_download,
            strict=strict,
            assets_dir=assets,
            **hub_kwargs,
            **kwargs,
        )

    @classmethod
    def _load_as_safetensor(cls, model: T, model_file: str, map_location: str, strict: bool) -> T:
        """LeRobot's loader; a checkpoint written before the network moved under ``model.`` (keys
        ``t5.*``, ``image_encoder.*``, ... at the top level) is renamed on the fly and loads unchanged."""
        from safetensors import safe_open

        with safe_open(model_file, "pt") as f:
            keys = list(f.keys())
        if not keys or any(k.startswith(NETWORK_PREFIX) for k in keys):
            return super()._load_as_safetensor(model, model_file, map_location, strict)
        from safetensors.torch import load_file, save_file

        with tempfile.TemporaryDirectory() as tmp:
            renamed = os.path.join(tmp, "model.safetensors")
            save_file({NETWORK_PREFIX + k: v for k, v in load_file(model_file).items()}, renamed)
            return super()._load_as_safetensor(model, renamed, map_location, strict)

    # ----------------------------------------------------------------------------- LeRobot API

    def get_optim_params(self) -> list[nn.Parameter]:
        return [p for p in self.parameters() if p.requires_grad]

    def reset(self) -> None:
        """The planner has no memory: nothing to reset between episodes."""

    def forward(self, batch: dict[str, Any], reduction: str = "mean") -> tuple[Tensor, dict]:
        """Token cross-entropy of the label given (instruction, depth, tactile).

        Args:
            batch: ``task`` (list[str]), the depth image (B, 1, H, W) in metres (the preprocessor converts
                ``config.depth_unit``), ``observation.state`` (B, 1) tactile, and the label
                ``config.label_key`` (list[str]).
            reduction: ``mean`` (a scalar) or ``none`` (per-sample loss, for LeRobot's sample weighting).

        Returns:
            (loss, {"token_accuracy": float, "sequence_accuracy": float}), accuracies under teacher forcing.
        """
        if self.config.label_key not in batch:
            raise ValueError(
                f"training batches need the label {self.config.label_key!r} (plan_mode={self.config.plan_mode!r})"
            )
        instructions, depth_m, tactile = self._inputs_from_batch(batch)
        targets = _as_text_list(batch[self.config.label_key], self.config.label_key, len(instructions))
        loss, per_sample, info = self.model.loss(instructions, depth_m, tactile, targets)
        if reduction == "none":
            return per_sample, info
        if reduction != "mean":
            raise ValueError(f"reduction must be 'mean' or 'none', got {reduction!r}")
        return loss, info

    @torch.inference_mode()
    def generate_text_batch(self, batch: dict[str, Any], constrained: bool | None = None) -> list[str]:
        """The decoded step (``next_step``) or plan (``infer_all``) for each sample of a LeRobot batch."""
        instructions, depth_m, tactile = self._inputs_from_batch(batch)
        return self.model.generate(instructions, depth_m, tactile, constrained)

    def supports_text_generation(self) -> bool:
        return True

    def generate_text(self, batch: dict[str, Any]) -> str:
        """LeRobot's text API (``main``): the text for a batch of one observation."""
        texts = self.generate_text_batch(batch)
        if len(texts) != 1:
            raise ValueError(f"generate_text takes a batch of one; got {len(texts)}. Use generate_text_batch")
        return texts[0]

    @torch.inference_mode()
    def predict_action_chunk(self, batch: dict[str, Any], **kwargs: Any) -> Tensor:
        """Step indices into ``all_steps()`` (-1 = not a valid step), shape (B, n): n=1 for ``next_step``,
        the plan (padded with -1) for ``infer_all``."""
        plans = [split_plan(t) for t in self.generate_text_batch(batch)]
        n = max(1, max(len(p) for p in plans))
        out = torch.full((len(plans), n), -1.0)
        for i, plan in enumerate(plans):
            for j, s in enumerate(plan):
                out[i, j] = _STEP_INDEX.get(s, -1)
        return out

    @torch.inference_mode()
    def select_action(self, batch: dict[str, Any], **kwargs: Any) -> Tensor:
        """(B, 1) float index of the next step in ``all_steps()`` (-1 if the output is not a valid step).

        The step text is what matters to ERRA: use ``generate_text``/``predict_next_step`` for it.
        """
        return self.predict_action_chunk(batch)[:, :1]

    # ----------------------------------------------------------------------------- raw-input API

    @torch.inference_mode()
    def predict_next_step(
        self,
        instructions: list[str],
        depth: np.ndarray | Tensor,
        tactile: np.ndarray | Tensor | list[int] | None = None,
        constrained: bool | None = None,
    ) -> list[str]:
        """The next action-language step for each observation.

        Args:
            instructions: B instructions.
            depth: (B, H, W) or (B, 1, H, W) depth in metres, float (numpy or torch).
            tactile: (B, 1) or (B,) of 0/1. Ignored (may be None) when ``use_tactile`` is False.
            constrained: override ``config.constrained_decoding``.

        Returns:
            B strings; in ``infer_all`` mode the first step of each predicted plan.
        """
        texts = self.predict_text(instructions, depth, tactile, constrained)
        if self.config.plan_mode == "infer_all":
            return [(split_plan(t) or [""])[0] for t in texts]
        return texts

    @torch.inference_mode()
    def predict_plan(
        self,
        instructions: list[str],
        depth: np.ndarray | Tensor,
        tactile: np.ndarray | Tensor | list[int] | None = None,
        constrained: bool | None = None,
    ) -> list[list[str]]:
        """``infer_all`` mode: the whole plan (list of steps, ending in "Done") for each observation."""
        if self.config.plan_mode != "infer_all":
            raise ValueError(
                "predict_plan needs plan_mode='infer_all'; this policy predicts the next step only"
            )
        return [split_plan(t) for t in self.predict_text(instructions, depth, tactile, constrained)]

    @torch.inference_mode()
    def predict_text(
        self,
        instructions: list[str],
        depth: np.ndarray | Tensor,
        tactile: np.ndarray | Tensor | list[int] | None = None,
        constrained: bool | None = None,
    ) -> list[str]:
        """The decoded text (a step, or a "; "-joined plan in ``infer_all`` mode). Arguments as
        :meth:`predict_next_step`."""
        instructions = _as_text_list(instructions, "instructions", None)
        depth_m = check_depth_m(depth, len(instructions))
        tac = None
        if self.config.use_tactile:
            if tactile is None:
                raise ValueError("tactile is required (shape (B,) of 0/1) when use_tactile=True")
            tac = check_tactile(tactile, len(instructions))
        return self.model.generate(instructions, depth_m, tac, constrained)

    # ----------------------------------------------------------------------------- internals

    @property
    def device(self) -> torch.device:
        return self.model.device

    def _inputs_from_batch(self, batch: dict[str, Any]) -> tuple[list[str], Tensor, Tensor | None]:
        if TASK_KEY not in batch:
            raise ValueError(f"batches need the instruction under {TASK_KEY!r} (list[str])")
        key = self.config.depth_key
        if key not in batch:
            raise ValueError(f"batches need the depth image under {key!r} (B, 1, H, W)")
        instructions = _as_text_list(batch[TASK_KEY], TASK_KEY, None)
        depth_m = check_depth_m(batch[key], len(instructions))  # metres: the preprocessor converted it
        tactile = None
        if self.config.use_tactile:
            if OBS_STATE not in batch:
                raise ValueError(
                    f"batches need the tactile bit under {OBS_STATE!r} (B, 1) when use_tactile=True"
                )
            tactile = check_tactile(batch[OBS_STATE], len(instructions))
        return instructions, depth_m, tactile


# --------------------------------------------------------------------------------- input checks


def _mkdir(path: Path) -> Path:
    path.mkdir(parents=True, exist_ok=True)
    return path


def _as_text_list(texts: Any, name: str, batch: int | None) -> list[str]:
    if isinstance(texts, str) or not isinstance(texts, (list, tuple)):
        raise ValueError(f"{name} must be a list of strings (one per sample), got {type(texts).__name__}")
    if not all(isinstance(t, str) for t in texts):
        raise ValueError(
            f"{name} must be a list of strings, got element types {sorted({type(t).__name__ for t in texts})}"
        )
    if not texts:
        raise ValueError(f"{name} is empty: need one string per sample")
    if batch is not None and len(texts) != batch:
        raise ValueError(f"{name} has {len(texts)} entries for a batch of {batch}")
    empty = [i for i, t in enumerate(texts) if not t.strip()]
    if empty:
        raise ValueError(f"{name} has empty strings at positions {empty}; give an instruction per sample")
    return list(texts)
