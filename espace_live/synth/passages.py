"""Named texts for the synthetic actor to speak (``--passage NAME``).

All are in the public domain (Lewis Carroll 1865 and 1871, Aesop in the 1912 IPA translation,
a traditional rhyme). They were picked for the mouth: many p/b/m closures, f/v lip–teeth
contacts and rounded vowels. ``alice`` is the default, from *Alice's Adventures in Wonderland*
like the paper's training text; the durations below are the neutral style's.
"""

from __future__ import annotations

from types import MappingProxyType

from espace_live.errors import UsageError

__all__ = ["DEFAULT_PASSAGE", "PASSAGES", "get_passage"]

DEFAULT_PASSAGE = "alice"

PASSAGES: MappingProxyType[str, str] = MappingProxyType(
    {
        # ≈ 13 s. Alice's Adventures in Wonderland, chapter I.
        "alice": (
            "Alice was beginning to get very tired of sitting by her sister on the bank, "
            "and of having nothing to do: once or twice she had peeped into the book her "
            "sister was reading, but it had no pictures or conversations in it."
        ),
        # ≈ 4.5 s. Traditional nursery rhyme.
        "piper": (
            "Peter Piper picked a peck of pickled peppers; where is the peck that Peter picked?"
        ),
        # ≈ 8.5 s. Through the Looking-Glass, chapter IV.
        "walrus": (
            "The time has come, the Walrus said, to talk of many things: of shoes and ships "
            "and sealing wax, of cabbages and kings."
        ),
        # ≈ 13 s. Aesop, The North Wind and the Sun (IPA Handbook, 1912).
        "northwind": (
            "The North Wind and the Sun were disputing which was the stronger, when a "
            "traveller came along wrapped in a warm cloak. They agreed that the one who first "
            "made the traveller take his cloak off should be considered stronger than the other."
        ),
        # ≈ 20 s. Alice's Adventures in Wonderland, chapter I.
        "rabbit": (
            "So she was considering in her own mind, as well as she could, for the hot day made "
            "her feel very sleepy and stupid, whether the pleasure of making a daisy-chain "
            "would be worth the trouble of getting up and picking the daisies, when suddenly a "
            "White Rabbit with pink eyes ran close by her. There was nothing so very remarkable "
            "in that."
        ),
    }
)


def get_passage(name: str) -> str:
    """Return the text of the passage called ``name``.

    Raises
    ------
    UsageError
        For an unknown name; the message lists the known ones.
    """
    try:
        return PASSAGES[name]
    except KeyError:
        raise UsageError(
            f"unknown passage {name!r}; known: {', '.join(sorted(PASSAGES))}"
        ) from None
