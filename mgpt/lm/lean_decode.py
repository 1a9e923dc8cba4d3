"""A lean greedy / sampling decode loop for the T5 motion-language model.

transformers' `generate()` spends most of a decoding step on machinery around the arithmetic: per
step it rebuilds attention masks, recomputes the relative position bias, grows its cache by
concatenation, runs the logits-processor list and the stopping criteria, and always computes the
logits of the whole vocabulary. This loop runs the model's encoder module once and the decoder
from the model's own weights (embeddings, norms, projections, plain or gated feed-forward, so any
T5 / Flan-T5 checkpoint works unchanged), copied once into a layout made for one token per row
(`_BlockWeights` says which and why) and kept until a weight changes. The cross-attention keys and
values of every layer are computed once; the self-attention keys and values go into a cache
allocated once for the longest answer; the position bias of every (query, key) pair is computed
once. The task grammar (`constraints.py`) is a table of allowed tokens per grammar state, and each
row's state follows from running counts (codes so far, boundary tokens seen), so no processor
re-reads the ids. When no row of the batch can answer text, only the logits of the tokens a motion
answer may hold (codes, boundaries, eos, pad: a few hundred of Flan-T5's 32k rows) are computed,
which the mask would otherwise throw away.

It is written by hand rather than on transformers' StaticCache because generate() with a static
cache still runs the per-step machinery above and the full-vocabulary output layer, which is
where the time goes at the batch sizes of serving and evaluation.

Equivalence with `generate()` under the same settings: greedy picks the same tokens (the same
arithmetic in another order, so logits differ in the last bits only); sampling applies
transformers' own temperature / top-k / top-p warpers in generate()'s order and draws with
`torch.multinomial` over the full logits width, so a seeded call consumes the random stream as
generate() does and draws the same tokens. Rows keep their place in the batch until every row
has finished (finished rows take pad, as generate() pads them). Beam search stays with
generate().

`LeanDecoder(model, compile=True)` runs the decoder step through torch.compile instead: a variant
of the step whose shapes do not change from step to step (`_static_step`: attention over the whole
cache with the positions not written yet masked, cache length rounded up to CACHE_BUCKET), so one
graph serves every step of a (batch size, prompt bucket, cache length). On the 2-core development
CPU it made a batch-1 step 13 % faster and a batch-32 step no faster, for a cold compile of 28 to
40 s per shape (benchmarks/bench_generate.py, docs/performance.md); hence off by default.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import torch
import torch.nn.functional as F
from transformers import LogitsProcessorList, T5ForConditionalGeneration
from transformers.activations import ACT2FN
from transformers.generation.logits_process import TemperatureLogitsWarper, TopKLogitsWarper, TopPLogitsWarper

from mgpt.lm.constraints import RowCounts, TaskConstraintProcessor

# Use the subset of the output layer when it covers at most this share of the logits; beyond
# it copying the rows costs more than it saves.
SUBSET_SHARE = 0.5
# The compiled step's self-attention cache length and padded prompt length are multiples of
# these many positions (each new shape compiles a graph).
CACHE_BUCKET = 64
PROMPT_BUCKET = 32


class LeanDecodeError(ValueError):
    """Settings the lean loop does not serve (beam search, a model that is not a T5)."""


@dataclass
class Sampling:
    """Sampling settings as generate() reads them; None for greedy."""

    temperature: float = 1.0
    top_k: int = 0
    top_p: float = 1.0

    def warpers(self) -> LogitsProcessorList:
        # The order and the skip rules of generate()'s _get_logits_processor for one beam.
        out = LogitsProcessorList()
        if self.temperature != 1.0:
            out.append(TemperatureLogitsWarper(self.temperature))
        if self.top_k != 0:
            out.append(TopKLogitsWarper(top_k=self.top_k, min_tokens_to_keep=1))
        if self.top_p < 1.0:
            out.append(TopPLogitsWarper(top_p=self.top_p, min_tokens_to_keep=1))
        return out


class LeanDecoder:
    """Decodes batches for one T5ForConditionalGeneration as its weights are at each call: a
    model trained further, loaded again or moved to another device is laid out again (see
    `_laid_out_weights`)."""

    def __init__(self, model: T5ForConditionalGeneration, compile: bool = False):
        if not isinstance(model, T5ForConditionalGeneration):
            raise LeanDecodeError(f"the lean decoder serves T5ForConditionalGeneration, got {type(model).__name__}")
        self.model = model
        # torch.compile of the fixed-shape step (see _static_step); compiled on the first call
        # of each (batch, cache length) and reused after.
        self._compiled_step = torch.compile(_static_step, dynamic=False, fullgraph=True) if compile else None
        self._weights: _DecoderWeights | None = None
        self._weights_of: tuple | None = None
        self._output: torch.Tensor | None = None

    @torch.no_grad()
    def decode(
        self,
        input_ids: torch.LongTensor,
        attention_mask: torch.LongTensor,
        constraint: TaskConstraintProcessor,
        max_new_tokens: int,
        sampling: Sampling | None = None,
    ) -> torch.LongTensor:
        """(B, 1 + steps) ids: the decoder start token, then each row's answer and pad after its
        eos, `steps` <= max_new_tokens (fewer when every row finished sooner), like generate()."""
        model, cfg = self.model, self.model.config
        device = input_ids.device
        batch = input_ids.shape[0]
        constraint.move_to(device)
        motion, min_c, max_c = constraint.is_motion, constraint.min_codes, constraint.max_codes
        if motion.shape[0] != batch:
            raise LeanDecodeError(f"the constraint describes {motion.shape[0]} rows, the batch has {batch}")

        encoder_out = model.encoder(input_ids=input_ids, attention_mask=attention_mask).last_hidden_state
        dtype = encoder_out.dtype
        compiled = self._compiled_step is not None
        if compiled:  # padded to a bucket length, so prompts of similar lengths share a graph
            pad = -(-input_ids.shape[1] // PROMPT_BUCKET) * PROMPT_BUCKET - input_ids.shape[1]
            encoder_out, attention_mask = F.pad(encoder_out, (0, 0, 0, pad)), F.pad(attention_mask, (0, pad))
        # Additive cross-attention mask as transformers builds it for sdpa: 0 where the prompt
        # has a token, the dtype's minimum on padding.
        cross_mask = torch.zeros(batch, 1, 1, attention_mask.shape[1], dtype=dtype, device=device)
        cross_mask.masked_fill_(attention_mask[:, None, None, :] == 0, torch.finfo(dtype).min)
        blocks = model.decoder.block
        heads, d_kv = cfg.num_heads, cfg.d_kv
        cross_kv = []
        for block in blocks:
            attn = block.layer[1].EncDecAttention
            # Keys stored transposed, (B, H, d_kv, S): q @ k is then a product of plain strided
            # blocks (no copy per step); likewise the self-attention cache below.
            k = attn.k(encoder_out).view(batch, -1, heads, d_kv).permute(0, 2, 3, 1).contiguous()
            v = attn.v(encoder_out).view(batch, -1, heads, d_kv).transpose(1, 2).contiguous()
            cross_kv.append((k, v))
        # The compiled step attends over the whole cache (positions not yet written masked), so
        # its shapes do not change from step to step; the length is rounded up so that answers
        # of similar budgets share one compiled graph.
        length = -(-max_new_tokens // CACHE_BUCKET) * CACHE_BUCKET if compiled else max_new_tokens
        # Zeros, not empty: the compiled step multiplies the masked positions' values by zero
        # weights, which garbage (NaN, inf) would turn into NaN.
        alloc = torch.zeros if compiled else torch.empty
        self_k = alloc(len(blocks), batch, heads, d_kv, length, dtype=dtype, device=device)
        self_v = alloc(len(blocks), batch, heads, length, d_kv, dtype=dtype, device=device)
        position_bias = blocks[0].layer[0].SelfAttention.compute_bias(length, length, device=device).to(dtype)
        if compiled:
            # Query t sees cached keys < t through the cache and its own key apart, whose bias
            # (relative position 0) is the diagonal's.
            own_bias = position_bias[:, :, :1, :1]
            not_yet = torch.ones(length, length, dtype=torch.bool, device=device).triu(0)
            position_bias = position_bias.masked_fill(not_yet, torch.finfo(dtype).min)
            positions = torch.arange(length, device=device)
            # A graph is specialised on strides too, and out[:, t] has those of out (they change
            # with the budget), so the step reads its tokens from one contiguous buffer.
            step_tokens = torch.empty(batch, dtype=torch.long, device=device)

        layout, weights = _DecoderLayout.of(model), self._laid_out_weights()
        rows, table = self._output_rows(constraint, motion)
        output = self._output_layer(rows)
        warpers = sampling.warpers() if sampling is not None else None
        out = torch.full((batch, 1 + max_new_tokens), cfg.pad_token_id, dtype=torch.long, device=device)
        out[:, 0] = cfg.decoder_start_token_id
        counts = RowCounts.empty(batch, device)
        steps = 0
        for t in range(max_new_tokens):
            if compiled:
                position = positions[t : t + 1]
                step_args = (
                    step_tokens.copy_(out[:, t]),
                    position,
                    self_k,
                    self_v,
                    cross_kv,
                    cross_mask,
                    position_bias,
                    own_bias,
                )
                hidden, new_k, new_v = self._compiled_step(layout, weights, *step_args)
                # Written here, not in the graph: a graph that mutates the cache copied all of it
                # in and out at each step (inductor did not write it in place).
                self_k.index_copy_(4, position, new_k)
                self_v.index_copy_(3, position, new_v)
            else:
                hidden = _step(layout, weights, out[:, t], t, self_k, self_v, cross_kv, cross_mask, position_bias)
            logits = (hidden @ output).float()
            state = constraint.state_of(counts, motion, min_c, max_c, t)
            scores = logits.masked_fill_(~table[state], float("-inf"))
            if warpers is None:
                chosen = scores.argmax(dim=-1)
                tokens = chosen if rows is None else rows[chosen]
            else:
                probs = F.softmax(warpers(out[:, : t + 1], scores), dim=-1)
                if rows is not None:  # back to the full width, so the draw is generate()'s
                    probs = torch.zeros(batch, cfg.vocab_size, device=device).index_copy_(1, rows, probs)
                tokens = torch.multinomial(probs, num_samples=1).squeeze(1)
            out[:, t + 1] = tokens
            counts = constraint.counts_after(counts, tokens)
            steps = t + 1
            if bool(counts.finished.all()):
                break
        return out[:, : 1 + steps]

    def _laid_out_weights(self) -> _DecoderWeights:
        """The decoder's weights in the step's layout, made again whenever a weight changed since
        the last call. A change is seen through each tensor's storage and version counter, which
        every in-place write bumps (optimizer steps, load_state_dict, `with torch.no_grad(): w.add_()`)
        except writes through `.data`, which bypass it; after those call `forget_weights()`."""
        tensors = [*self.model.decoder.parameters(), self.model.lm_head.weight]
        try:
            key = tuple((t.data_ptr(), t._version, t.dtype, t.device) for t in tensors)
        except RuntimeError:  # inference-mode tensors keep no version counter: never reuse
            key = None
        if key is None or key != self._weights_of:
            self._weights = self._output = None  # the old copy goes before the new one is made
            self._weights, self._weights_of = _decoder_weights(self.model), key
        return self._weights

    def _output_layer(self, rows: torch.Tensor | None) -> torch.Tensor:
        """The output layer input-major, (d_model, rows or vocab), for the reason _BlockWeights
        gives. A few hundred motion rows are copied at each call; the whole layer (67 MB for
        t5-small) only once a batch answers text, and then kept with the laid-out weights."""
        weight = self.model.lm_head.weight
        if rows is not None:
            return weight[rows].t().contiguous()
        if self._output is None:
            self._output = weight.t().contiguous()
        return self._output

    def forget_weights(self) -> None:
        """Drop the laid-out weights (after writing a weight through `.data`)."""
        self._weights = self._weights_of = self._output = None

    def _output_rows(
        self, constraint: TaskConstraintProcessor, motion: torch.Tensor
    ) -> tuple[torch.Tensor | None, torch.Tensor]:
        """The output-layer rows to compute (None: all) and the allowed-token table over them."""
        reachable = [constraint.DONE]
        if bool(motion.any()):
            reachable += [constraint.START, constraint.CODES, constraint.CODES_OR_END, constraint.END, constraint.EOS]
        if not bool(motion.all()):
            reachable += [constraint.TEXT_FIRST, constraint.TEXT]
        needed = constraint.table[reachable].any(dim=0).nonzero().squeeze(1)
        if needed.numel() > SUBSET_SHARE * constraint.table.shape[1]:
            return None, constraint.table
        return needed, constraint.table[:, needed]


class _DecoderLayout(NamedTuple):
    """The decoder's sizes and settings a step needs (constants of a compiled graph)."""

    heads: int
    d_kv: int
    d_ff: int
    eps: float
    gated: bool
    act: str
    scale_output: bool

    @classmethod
    def of(cls, model: T5ForConditionalGeneration) -> _DecoderLayout:
        cfg = model.config
        return cls(
            cfg.num_heads,
            cfg.d_kv,
            cfg.d_ff,
            cfg.layer_norm_epsilon,
            cfg.is_gated_act,
            cfg.dense_act_fn,
            cfg.scale_decoder_outputs,
        )


class _BlockWeights(NamedTuple):
    """One decoder block's weights as a one-token step reads them. The self-attention's q, k, v
    projections are one input-major (d_model, 3 * inner) matrix and the feed-forward input
    projection(s) likewise (d_model, d_ff) or (d_model, 2 * d_ff) when gated: a (1, d_model) row
    times an input-major matrix streamed the weights about 1.5x faster than nn.Linear's (out, in)
    layout on the development CPU (benchmarks/bench_weight_layout.py; a batch-1 step is bound by
    reading its weights), and one product instead of three saves the calls. The other projections keep their
    own layout, which reads as fast."""

    self_norm: torch.Tensor
    qkv: torch.Tensor
    self_o: torch.Tensor
    cross_norm: torch.Tensor
    cross_q: torch.Tensor
    cross_o: torch.Tensor
    ff_norm: torch.Tensor
    wi: torch.Tensor
    wo: torch.Tensor


class _DecoderWeights(NamedTuple):
    """The decoder's weights for one-token steps (the output layer apart: LeanDecoder._output_layer)."""

    embedding: torch.Tensor
    blocks: list[_BlockWeights]
    final_norm: torch.Tensor


def _decoder_weights(model: T5ForConditionalGeneration) -> _DecoderWeights:
    """The decoder's weights laid out for one-token steps: a copy of the projections named in
    _BlockWeights (44 MB for t5-small, about 30 ms on the development CPU, hence kept between
    calls by LeanDecoder)."""
    out = []
    for block in model.decoder.block:
        self_layer, cross_layer, ff_layer = block.layer
        attn, cross, ff = self_layer.SelfAttention, cross_layer.EncDecAttention, ff_layer.DenseReluDense
        wi = [ff.wi_0.weight, ff.wi_1.weight] if model.config.is_gated_act else [ff.wi.weight]
        out.append(
            _BlockWeights(
                self_layer.layer_norm.weight,
                torch.cat([attn.q.weight, attn.k.weight, attn.v.weight]).t().contiguous(),
                attn.o.weight,
                cross_layer.layer_norm.weight,
                cross.q.weight,
                cross.o.weight,
                ff_layer.layer_norm.weight,
                torch.cat(wi).t().contiguous(),
                ff.wo.weight,
            )
        )
    return _DecoderWeights(model.decoder.embed_tokens.weight, out, model.decoder.final_layer_norm.weight)


def _step(
    layout: _DecoderLayout,
    weights: _DecoderWeights,
    tokens: torch.Tensor,
    t: int,
    self_k: torch.Tensor,
    self_v: torch.Tensor,
    cross_kv: list[tuple[torch.Tensor, torch.Tensor]],
    cross_mask: torch.Tensor,
    position_bias: torch.Tensor,
) -> torch.Tensor:
    """The decoder at position t for one token per row: (B, d_model) final hidden states,
    scaled as T5ForConditionalGeneration scales them before its output layer."""
    batch = tokens.shape[0]
    hidden = F.embedding(tokens[:, None], weights.embedding)
    bias = position_bias[:, :, t : t + 1, : t + 1]
    for i, w in enumerate(weights.blocks):
        q, k, v = _self_qkv(layout, w, hidden)
        self_k[i, :, :, :, t] = k
        self_v[i, :, :, t] = v
        a = _attend(q, self_k[i, :, :, :, : t + 1], self_v[i, :, :, : t + 1], bias)
        hidden = hidden + F.linear(a.transpose(1, 2).reshape(batch, 1, -1), w.self_o)
        hidden = _cross_attend_and_feed_forward(layout, w, hidden, cross_kv[i], cross_mask)
    return _output_hidden(layout, hidden, weights.final_norm)


def _static_step(
    layout: _DecoderLayout,
    weights: _DecoderWeights,
    tokens: torch.Tensor,
    position: torch.Tensor,
    self_k: torch.Tensor,
    self_v: torch.Tensor,
    cross_kv: list[tuple[torch.Tensor, torch.Tensor]],
    cross_mask: torch.Tensor,
    cached_bias: torch.Tensor,
    own_bias: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """_step with shapes that do not depend on the step, for torch.compile: the position is a
    (1,) tensor, attention runs over the whole cache with `cached_bias` (the position bias with
    the dtype's minimum at the positions not written yet, whose softmax weights are exactly zero)
    plus the step's own key and value, and the cache is only read. Returns the hidden states and
    the step's keys (L, B, H, d_kv, 1) and values (L, B, H, 1, d_kv) for the caller to write at
    `position`. A compiled graph then serves every step of a (batch, cache length) instead of
    recompiling per step."""
    batch = tokens.shape[0]
    hidden = F.embedding(tokens[:, None], weights.embedding)
    bias = cached_bias.index_select(2, position)
    new_k, new_v = [], []
    for i, w in enumerate(weights.blocks):
        q, k, v = _self_qkv(layout, w, hidden)
        k, v = k[..., None], v[:, :, None]
        scores = torch.cat([q @ self_k[i] + bias, q @ k + own_bias], dim=-1)
        attention = torch.softmax(scores, dim=-1)
        a = attention[..., :-1] @ self_v[i] + attention[..., -1:] @ v
        new_k.append(k)
        new_v.append(v)
        hidden = hidden + F.linear(a.transpose(1, 2).reshape(batch, 1, -1), w.self_o)
        hidden = _cross_attend_and_feed_forward(layout, w, hidden, cross_kv[i], cross_mask)
    return _output_hidden(layout, hidden, weights.final_norm), torch.stack(new_k), torch.stack(new_v)


def _self_qkv(
    layout: _DecoderLayout, w: _BlockWeights, hidden: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The self-attention's query (B, H, 1, d_kv), key and value (B, H, d_kv) of one step."""
    batch = hidden.shape[0]
    qkv = (_rms_norm(hidden, w.self_norm, layout.eps) @ w.qkv).view(batch, 3, layout.heads, layout.d_kv)
    return qkv[:, 0, :, None], qkv[:, 1], qkv[:, 2]


def _cross_attend_and_feed_forward(
    layout: _DecoderLayout,
    w: _BlockWeights,
    hidden: torch.Tensor,
    cross_kv: tuple[torch.Tensor, torch.Tensor],
    cross_mask: torch.Tensor,
) -> torch.Tensor:
    """The second half of a decoder block for one step: cross-attention over the encoder's
    precomputed keys and values, then the feed-forward layer (each with its norm and residual).
    Dropout is left out: the loop decodes as the model in eval mode does."""
    batch = hidden.shape[0]
    q = F.linear(_rms_norm(hidden, w.cross_norm, layout.eps), w.cross_q)
    a = _attend(q.view(batch, 1, layout.heads, layout.d_kv).transpose(1, 2), cross_kv[0], cross_kv[1], cross_mask)
    hidden = hidden + F.linear(a.transpose(1, 2).reshape(batch, 1, -1), w.cross_o)
    h = _rms_norm(hidden, w.ff_norm, layout.eps) @ w.wi
    act = ACT2FN[layout.act]
    h = act(h[..., : layout.d_ff]) * h[..., layout.d_ff :] if layout.gated else act(h)
    # Flan-T5 keeps wo in float32 when the rest is half precision; T5's own layer casts so too.
    return hidden + F.linear(h.to(w.wo.dtype), w.wo)


def _rms_norm(hidden: torch.Tensor, weight: torch.Tensor, eps: float) -> torch.Tensor:
    """T5LayerNorm's arithmetic: the mean square in float32, no mean subtracted, no bias."""
    if hidden.dtype == weight.dtype == torch.float32:
        # One fused call instead of six (a step makes 19 norms); the equality tests hold with it.
        return torch.rms_norm(hidden, weight.shape, weight, eps)
    variance = hidden.to(torch.float32).pow(2).mean(-1, keepdim=True)
    hidden = hidden * torch.rsqrt(variance + eps)
    if weight.dtype in (torch.float16, torch.bfloat16):
        hidden = hidden.to(weight.dtype)
    return weight * hidden


def _output_hidden(layout: _DecoderLayout, hidden: torch.Tensor, final_norm: torch.Tensor) -> torch.Tensor:
    """The decoder's final norm, and T5 v1.0's rescaling before a tied output layer."""
    hidden = _rms_norm(hidden, final_norm, layout.eps)[:, 0]
    if layout.scale_output:
        hidden = hidden * (hidden.shape[-1] ** -0.5)
    return hidden


def _attend(q: torch.Tensor, k_t: torch.Tensor, v: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Attention of one query position, k_t the keys transposed (B, H, d_kv, S): softmax(q k_t +
    mask) v, unscaled and with the position bias as the additive mask, as T5 attends. Written out
    because for a single query the fused CPU kernel of scaled_dot_product_attention with a mask
    took about an eighth of a batch-32 step."""
    return torch.softmax(q @ k_t + mask, dim=-1) @ v
