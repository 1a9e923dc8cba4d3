"""Load the official pretrained T2M evaluator (`text_mot_match/model/finest.tar`) without running code.

The checkpoint is a dict with one state dict per network: "text_encoder", "movement_encoder",
"motion_encoder" (plus optimizer states and counters, ignored). Their parameter names follow the
layer layout described for the evaluator; `OFFICIAL_NAME_MAP` maps each onto the modules of
`EvaluatorModel`:

| official (network.param) | shape at official sizes | here |
| --- | --- | --- |
| text_encoder.pos_emb | Linear 15 -> 300 | text_encoder.pos_proj |
| text_encoder.input_emb | Linear 300 -> 512 | text_encoder.input_proj |
| text_encoder.gru | BiGRU 512 -> 512 | text_encoder.gru |
| text_encoder.output_net.{0,1,3} | Linear 1024->512, LayerNorm 512, Linear 512->512 | text_encoder.head.{0,1,3} |
| text_encoder.hidden | (2, 1, 512) | text_encoder.initial_state |
| movement_encoder.main.0 | Conv1d 259 -> 512, k 4 | movement_encoder.conv1 |
| movement_encoder.main.3 | Conv1d 512 -> 512, k 4 | movement_encoder.conv2 |
| movement_encoder.out_net | Linear 512 -> 512 | movement_encoder.proj |
| motion_encoder.input_emb | Linear 512 -> 1024 | motion_encoder.input_proj |
| motion_encoder.gru | BiGRU 1024 -> 1024 | motion_encoder.gru |
| motion_encoder.output_net.{0,1,3} | Linear 2048->1024, LayerNorm 1024, Linear 1024->512 | motion_encoder.head.{0,1,3} |
| motion_encoder.hidden | (2, 1, 1024) | motion_encoder.initial_state |

The word vectors are not in the checkpoint: they come from the GloVe word files
(`WordVocabulary.from_folder`), 300-d for the official model.
"""

from __future__ import annotations

from pathlib import Path

import torch

from mgpt.checkpoint.folders import CheckpointError
from mgpt.checkpoint.torch_file import load_weights_only
from mgpt.evaluator.config import EvaluatorConfig
from mgpt.evaluator.model import EvaluatorModel
from mgpt.evaluator.words import WordVocabulary

OFFICIAL_NETWORKS = ("text_encoder", "movement_encoder", "motion_encoder")

# Prefix renames inside each network; GRU parameter names (weight_ih_l0, ...) are PyTorch's own.
OFFICIAL_NAME_MAP: dict[str, dict[str, str]] = {
    "text_encoder": {
        "pos_emb.": "pos_proj.",
        "input_emb.": "input_proj.",
        "gru.": "gru.",
        "output_net.": "head.",
        "hidden": "initial_state",
    },
    "movement_encoder": {"main.0.": "conv1.", "main.3.": "conv2.", "out_net.": "proj."},
    "motion_encoder": {
        "input_emb.": "input_proj.",
        "gru.": "gru.",
        "output_net.": "head.",
        "hidden": "initial_state",
    },
}


class OfficialCheckpointError(RuntimeError):
    """The official evaluator files are missing, or their parameters do not fit the model."""


def _rename(network: str, name: str) -> str:
    for old, new in OFFICIAL_NAME_MAP[network].items():
        if name == old or (old.endswith(".") and name.startswith(old)):
            return f"{network}.{new}{name[len(old) :]}"
    raise OfficialCheckpointError(f"unexpected parameter {network}.{name} in the official checkpoint")


def official_to_state_dict(checkpoint: dict) -> dict[str, torch.Tensor]:
    """The three official state dicts -> one `EvaluatorModel` state dict (without word vectors)."""
    if not isinstance(checkpoint, dict) or not all(isinstance(checkpoint.get(n, {}), dict) for n in OFFICIAL_NETWORKS):
        raise OfficialCheckpointError(
            f"the official checkpoint holds a {type(checkpoint).__name__}, not the dict of "
            f"the networks {', '.join(OFFICIAL_NETWORKS)}"
        )
    absent = [n for n in OFFICIAL_NETWORKS if n not in checkpoint]
    if absent:
        raise OfficialCheckpointError(f"checkpoint lacks the networks {', '.join(absent)} (keys: {sorted(checkpoint)})")
    return {_rename(net, name): value for net in OFFICIAL_NETWORKS for name, value in checkpoint[net].items()}


def load_official_weights(model: EvaluatorModel, checkpoint: dict) -> None:
    """Copy official parameters into `model`; every encoder parameter must be present and fit."""
    state = official_to_state_dict(checkpoint)
    own = {k: v for k, v in model.state_dict().items() if not k.startswith("word_embedding.")}
    missing = sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own))
    if missing or unexpected:
        raise OfficialCheckpointError(f"official checkpoint does not match: missing {missing}, unexpected {unexpected}")
    wrong = [
        f"{k}: checkpoint {tuple(state[k].shape)} vs model {tuple(v.shape)}"
        for k, v in own.items()
        if state[k].shape != v.shape
    ]
    if wrong:
        raise OfficialCheckpointError("official parameter shapes differ (check word_dim/sizes): " + "; ".join(wrong))
    model.load_state_dict(state, strict=False)


def load_official_evaluator(
    checkpoint_path: str | Path,
    glove_dir: str | Path,
    vectors_name: str = "our_vab_data.npy",
    cfg: EvaluatorConfig | None = None,
) -> tuple[EvaluatorModel, WordVocabulary]:
    """The official evaluator (`finest.tar` of text_mot_match) with its GloVe word files.

    glove_dir holds `our_vab_words.pkl` and `vectors_name` (4199 x 300 for the official model).
    Loaded with `torch.load(weights_only=True)` (mgpt.checkpoint.torch_file) and a restricted
    unpickler: nothing in the files can run code. The model is returned in eval mode.
    """
    checkpoint_path, glove_dir = Path(checkpoint_path), Path(glove_dir)
    missing = [
        str(p) for p in (checkpoint_path, glove_dir / "our_vab_words.pkl", glove_dir / vectors_name) if not p.is_file()
    ]
    if missing:
        raise OfficialCheckpointError(
            "official evaluator files are missing: " + ", ".join(missing) + " (the checkpoint is "
            "text_mot_match/model/finest.tar of the T2M release; the GloVe word files come with it)"
        )
    vocab = WordVocabulary.from_folder(glove_dir, vectors_name)
    assert vocab.vectors is not None  # from_folder always loads vectors
    cfg = cfg or EvaluatorConfig(word_dim=vocab.vectors.shape[1])
    try:
        checkpoint = load_weights_only(checkpoint_path)
    except CheckpointError as err:
        raise OfficialCheckpointError(f"official evaluator: {err}") from None
    model = EvaluatorModel(cfg, word_vectors=torch.from_numpy(vocab.vectors))
    load_official_weights(model, checkpoint)
    return model.eval(), vocab
