#!/usr/bin/env python3
"""Writes `datasets/tokenizer/tokenizer.json`: a tiny stand-in for PaliGemma's tokenizer (a
SentencePiece-style BPE, 257k tokens, ~17 MB) with the same special tokens at the same ids:
<pad> = 0, <eos> = 1, <bos> = 2, <unk> = 3. Words carry a leading "▁" as in SentencePiece.

The BPE is trained on the fixtures' instructions and sub-task descriptions plus the "Task: …;\n"
template, to a vocabulary of 300, so that the crate's tests tokenise real prompts into a
handful of tokens; characters outside the training alphabet become <unk>.

Like PaliGemma's file, the post-processor adds <bos> in front of every encoding; the crate encodes
without special tokens and places BOS/EOS itself, so it does not depend on that.

Run: python3 -m venv /work/venvs/tokenizers && /work/venvs/tokenizers/bin/pip install tokenizers==0.22.2
     /work/venvs/tokenizers/bin/python scripts/data/make_tokenizer.py
"""
import pathlib

from tokenizers import Tokenizer, decoders, models, pre_tokenizers, processors, trainers

OUT = pathlib.Path(__file__).resolve().parents[2] / "datasets" / "tokenizer" / "tokenizer.json"
SPECIAL = ["<pad>", "<eos>", "<bos>", "<unk>"]

CORPUS = [
    "Task: put the cup in the sink;\n",
    "Task: pick up the red block and place it in the bowl fast;\n",
    "Task: open the drawer slowly;\n",
    "Task: move the marker to the left of the plate at medium speed;\n",
    "pick up the cup",
    "place the cup in the sink",
    "reach for the red block",
    "grasp the block",
    "open the drawer",
    "close the drawer",
    "this is a brown wooden chair next to the table",
    "the table is in the middle of the room",
    "move to the left",
    "put it down",
]


def main():
    tok = Tokenizer(models.BPE(unk_token="<unk>"))
    tok.pre_tokenizer = pre_tokenizers.Metaspace(replacement="▁", prepend_scheme="first")
    tok.decoder = decoders.Metaspace(replacement="▁", prepend_scheme="first")
    alphabet = sorted(set("".join(CORPUS)) | set("abcdefghijklmnopqrstuvwxyz0123456789.,;:!?'-\n"))
    trainer = trainers.BpeTrainer(
        vocab_size=300, special_tokens=SPECIAL, initial_alphabet=alphabet, show_progress=False
    )
    tok.train_from_iterator(CORPUS * 4, trainer)
    bos = tok.token_to_id("<bos>")
    tok.post_processor = processors.TemplateProcessing(
        single="<bos> $A", pair="<bos> $A $B", special_tokens=[("<bos>", bos)]
    )
    for i, name in enumerate(SPECIAL):
        assert tok.token_to_id(name) == i, (name, tok.token_to_id(name))
    OUT.parent.mkdir(parents=True, exist_ok=True)
    tok.save(str(OUT))
    print(f"wrote {OUT} ({OUT.stat().st_size} bytes, {tok.get_vocab_size()} tokens)")
    for text in ["Task: put the cup in the sink;\n", "pick up the cup"]:
        enc = tok.encode(text, add_special_tokens=False)
        print(repr(text), enc.ids, enc.tokens)


if __name__ == "__main__":
    main()
