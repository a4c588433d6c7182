"""Reference embeddings of the tiny CLIP checkpoint of crates/grifdata-train/tests/it/clip.rs,
computed by Hugging Face transformers, for tests/golden/clip_tiny_hf.json.

Remake the golden file (needs torch and transformers, e.g. in the venv of bench/setup_torch.sh
plus `pip install transformers`):

    GRIFDATA_CLIP_FIXTURE=/tmp/clip-tiny cargo test -p grifdata-train --test it clip::six_channel
    python crates/grifdata-train/tests/golden/clip_reference.py /tmp/clip-tiny > crates/grifdata-train/tests/golden/clip_tiny_hf.json

The pixels and sentences are the test's own (`pixels`, `SENTENCES`).
"""
import json
import sys

import torch
import transformers
from transformers import CLIPModel, PreTrainedTokenizerFast

IMAGE = 16
SENTENCES = [
    "paint the block red",
    "Paint the BLOCK blue",
    "the block the block the block the block the block the block",
]


def features(out, name):
    # transformers 4 returns the projected embeddings; 5 may return an output object.
    if isinstance(out, torch.Tensor):
        return out
    return getattr(out, name, None) if getattr(out, name, None) is not None else out.pooler_output


def main():
    d = sys.argv[1]
    model = CLIPModel.from_pretrained(d, torch_dtype=torch.float32).eval()
    tok = PreTrainedTokenizerFast(tokenizer_file=f"{d}/tokenizer.json", pad_token="<|endoftext|>")
    n = 2
    flat = torch.tensor(
        [((i * 7919) % 1000) / 500.0 - 1.0 for i in range(n * 3 * IMAGE * IMAGE)],
        dtype=torch.float32,
    )
    pixels = flat.reshape(n, 3, IMAGE, IMAGE)
    enc = tok(SENTENCES, padding=True, return_tensors="pt", max_length=12, truncation=True)
    with torch.no_grad():
        image = features(model.get_image_features(pixel_values=pixels), "image_embeds")
        text = features(
            model.get_text_features(input_ids=enc["input_ids"], attention_mask=enc["attention_mask"]),
            "text_embeds",
        )
    ids = [
        [int(t) for t, m in zip(row, mask) if m]
        for row, mask in zip(enc["input_ids"].tolist(), enc["attention_mask"].tolist())
    ]
    json.dump(
        {
            "made_by": f"crates/grifdata-train/tests/golden/clip_reference.py, transformers {transformers.__version__}, torch {torch.__version__}",
            "input_ids": ids,
            "image_embeds": image.tolist(),
            "text_embeds": text.tolist(),
        },
        sys.stdout,
        indent=1,
    )
    print()


if __name__ == "__main__":
    main()
