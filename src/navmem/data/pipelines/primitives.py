"""Navigation primitives of R2R/RxR instructions (Move-to-Anything, Appendix B.1, Tab. 7): clauses and classes.

Move-to-Anything splits VLN-CE instructions into clauses and maps each to one of four primitives:

* **move** — direct displacement without turning or crossing a region boundary ("walk past the sofa");
* **situation** — a pure contextual description without an explicit action request ("you will see a
  table on your left"), and holding still ("wait in the doorway of the dining room", Move-to-Anything's example);
* **change direction** — an orientation change without necessary displacement ("turn left");
* **change region** — crossing a spatial boundary or switching areas: entering or leaving rooms or floors
  ("walk towards the bathroom", Move-to-Anything's example; "go up the stairs"; "exit the bedroom").

Move-to-Anything used GPT-4o plus manual checks. Here a documented rule-based classifier does the same without a
model, and `ChatPrimitiveClassifier` asks any chat model (an injected `complete(messages) -> str`); both
count a corpus in `navmem.data.pipelines.primitive_stats`.

**Clause splitting** (`split_clauses`): sentences end at `.`, `!`, `?` or `;`. Inside a sentence a comma,
"and", "then" (and runs of them: ", and then") end a clause only when the next word opens a new clause: an
action verb of `CLAUSE_VERBS` ("go past the table and chairs" stays whole, "go past the table and turn left"
splits), a subject ("you", "there", "it", "this"), or a subordinator (see below), and only when the
words before it hold a verb or subject ("At the top, turn left" is one clause). A subordinator
(until, when, once, after, before, as soon as) starts a clause when a subject or an -ing form follows it
("walk until you reach the kitchen" splits; "stop before the door" does not).

**Classification** (`classify_clause`), the first rule that fires wins:

1. *situation (hold)*: the clause's head verb (its first verb) is a holding verb, `HOLD_VERBS`
   (stop, wait, stand, stay, pause, remain, halt).
2. *change region*, given a motion verb (`MOTION_VERBS`, which include enter/exit/leave) in the clause:
   enter/exit/leave (any form); going upstairs/downstairs or up/down/climbing/taking the stairs (a stair
   noun heading the phrase after up/down/climb/take/...; "down the hall, past the stairs" is a move); a crossing
   preposition (into, onto, out of, out, inside, outside, through, to, towards, toward) followed by a noun
   phrase (a determiner, at most two modifiers) whose head — its last word before a function word — is a
   room noun (`ROOM_NOUNS`: bedroom, hallway, kitchen, room, ...; "the kitchen island" is an island, so
   walking to it is a move); into/out (of)/
   through a passage noun (`PASSAGE_NOUNS`: door, doorway, archway, ...); reaching/arriving at/getting to
   a room noun; "go inside" / "go outside".
3. *change direction*: a turning verb (`TURN_VERBS`: turn, rotate, veer, bear, face, ...), "make/take/hang a
   (sharp, second, ...) left/right/u-turn", or a motion verb directly followed by left/right/around ("go left", "head right").
4. *move*: any other clause with a motion verb ("walk down the hallway", "go past the kitchen", "go to the
   door" — a door is an object to move to unless one goes through it).
5. *situation (description)*: everything else — no action is requested ("there is a door on your left").

Region beats direction in one clause ("turn left into the kitchen" crosses a boundary, so it is counted
where the boundary is); walking *along*, *down*, *across* or *past* a room stays a move (no crossing).
The rules read English only; filter RxR by language first (`navmem primitives --language en`).
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Sequence
from enum import Enum


class Primitive(str, Enum):
    """The four navigation primitives of Move-to-Anything's Tab. 7, in its row order."""

    MOVE = "move"
    SITUATION = "situation"
    CHANGE_DIRECTION = "change direction"
    CHANGE_REGION = "change region"


PRIMITIVES: tuple[Primitive, ...] = tuple(Primitive)
# Move-to-Anything's Tab. 7 (R2R + RxR, GPT-4o + manual check): clause counts per primitive.
SEED_TABLE7: dict[Primitive, int] = {
    Primitive.MOVE: 227_189,
    Primitive.SITUATION: 200_143,
    Primitive.CHANGE_DIRECTION: 70_320,
    Primitive.CHANGE_REGION: 43_274,
}


def _forms(*bases: str) -> frozenset[str]:
    """Each base verb with its regular inflections (walk → walks, walking, walked; move → moving)."""
    out: set[str] = set()
    for base in bases:
        out |= {base, base + "s", base + "ed", base + "ing"}
        if base.endswith("e"):
            out |= {base[:-1] + "ing", base + "d"}
        if base.endswith(("ch", "sh", "ss", "o")):
            out.add(base + "es")
    return frozenset(out)


# Irregular forms are listed by hand; "left" is deliberately NOT a form of "leave" (it is a direction).
HOLD_VERBS = _forms("stop", "wait", "stand", "stay", "pause", "remain", "halt") | {"stopping", "stood"}
TURN_VERBS = _forms("turn", "rotate", "pivot", "veer", "bear", "swing", "spin", "face")
REGION_VERBS = _forms("enter", "exit", "leave", "reenter", "re-enter") | {"leaving"}
MOTION_VERBS = (
    _forms(
        "walk", "go", "move", "head", "proceed", "continue", "keep", "step", "pass", "cross", "follow",
        "approach", "reach", "travel", "come", "get", "navigate", "advance", "climb", "descend", "ascend",
        "jog", "run", "circle", "round", "curve", "take", "make", "hang", "carry", "back", "exit", "enter",
        "leave", "reenter", "re-enter", "arrive", "loop", "wind", "use",
    )
    | {"went", "gone", "goes", "going", "came", "got", "took", "taken", "made", "kept", "ran", "leaving"}
    | TURN_VERBS
)
CLAUSE_VERBS = MOTION_VERBS | HOLD_VERBS | _forms("look", "do", "find", "see", "notice")
SUBJECTS = frozenset({"you", "you'll", "you're", "there", "there's", "it", "it's", "this", "that's", "we", "i"})
SUBORDINATORS = frozenset({"until", "till", "when", "once", "after", "before", "as", "whenever"})
CONNECTORS = frozenset({"and", "then", "now", "next", "finally", "also", "so"})

ROOM_NOUNS = frozenset({
    "room", "rooms", "bedroom", "bathroom", "kitchen", "hallway", "hall", "corridor", "lounge", "office",
    "study", "closet", "lobby", "foyer", "entryway", "porch", "patio", "balcony", "garage", "laundry", "den",
    "library", "gym", "nursery", "basement", "attic", "deck", "yard", "backyard", "washroom", "restroom",
    "pantry", "sauna", "spa", "theater", "bedrooms", "bathrooms", "hallways", "area", "landing", "loft",
    "veranda", "terrace", "garden", "courtyard", "stairwell", "stairway", "staircase", "outside", "inside",
    "upstairs", "downstairs", "level", "floor", "wing", "suite", "nook", "alcove", "passage", "passageway",
})
PASSAGE_NOUNS = frozenset({"door", "doors", "doorway", "doorways", "archway", "arch", "entrance", "entry",
                           "opening", "gate", "threshold", "exit", "french"})
STAIR_NOUNS = frozenset({"stairs", "stair", "staircase", "steps", "stairway", "stairwell", "flight"})
STAIR_LEADS = ("up", "down", "climb", "climbs", "climbing", "ascend", "ascending", "descend", "descending",
               "take", "taking", "use", "using")
TURN_MODIFIERS = frozenset({"sharp", "slight", "hard", "quick", "immediate", "soft", "full", "second", "third",
                            "first", "next", "other", "big", "small"})
CROSSING_PREPS = ("into", "onto", "out of", "out", "inside", "outside", "through", "to", "towards", "toward",
                  "in to", "inside of", "outside of")
PASSAGE_PREPS = ("into", "out of", "out", "through", "out through", "in through")
DETERMINERS = frozenset({"the", "a", "an", "that", "this", "your", "its", "another", "other", "next", "first",
                         "second", "third", "last", "same", "one"})
# Part words: followed by "of" they head the phrase ("to the left of the bathroom" is a side, not a
# destination); elsewhere they are modifiers ("the front door").
NOT_MODIFIERS = frozenset({"left", "right", "side", "end", "front", "back", "top", "bottom", "middle",
                           "edge", "corner", "center", "centre", "far", "near"})

# Words that end a noun phrase (prepositions, conjunctions, adverbs of direction).
FUNCTION_WORDS = frozenset({
    "of", "to", "into", "onto", "on", "in", "at", "by", "with", "from", "across", "past", "through", "toward",
    "towards", "near", "beside", "behind", "between", "along", "around", "over", "under", "up", "down", "off",
    "out", "inside", "outside", "opposite", "next", "until", "till", "before", "after", "when", "where",
    "while", "once", "as", "then", "and", "or", "but", "so", "that", "which", "there", "here", "straight",
    "ahead", "forward", "again", "for", "is", "are", "you", "your",
})
_WORD = re.compile(r"[a-z]+(?:[-'][a-z]+)*")
_SENTENCE_END = re.compile(r"[.!?;]+")


# ----------------------------------------------------------------------------------- clauses
def _words(text: str) -> list[str]:
    return _WORD.findall(text.lower())


def _opens_clause(words: Sequence[str]) -> bool:
    """Whether a word run (after a comma/and/then) starts a new clause rather than continuing a phrase."""
    # Drop leading connectors only ("and then turn"), keep the first real word.
    i = 0
    while i < len(words) and words[i] in CONNECTORS:
        i += 1
    rest = list(words[i:])
    if not rest:
        return False
    head = rest[0]
    if head in CLAUSE_VERBS or head in SUBJECTS:
        return True
    if head in SUBORDINATORS or (head == "as" and rest[1:3] == ["soon", "as"]):
        return _subordinate_follows(rest)
    # "slowly walk", "carefully turn": one adverb before the verb.
    return head.endswith("ly") and len(rest) > 1 and rest[1] in CLAUSE_VERBS


def _subordinate_follows(words: Sequence[str]) -> bool:
    """After a subordinator: a subject or an -ing form makes it a clause ("until you reach", "after passing")."""
    skip = 3 if words[:3] == ["as", "soon", "as"] else 1
    nxt = words[skip] if len(words) > skip else ""
    return nxt in SUBJECTS or (nxt.endswith("ing") and len(nxt) > 4)


def _has_predicate(tokens: Sequence[str]) -> bool:
    """Whether a clause-so-far holds a verb or a subject (so it can stand on its own)."""
    words = _words(" ".join(tokens))
    # A subject counts only with something after it: "there is", "you are" — not "with the bed behind you".
    return any(w in CLAUSE_VERBS or (w in SUBJECTS and i + 1 < len(words)) for i, w in enumerate(words))


def split_sentences(text: str) -> list[str]:
    """An instruction → its sentences (split at . ! ? ;), stripped, empty ones dropped."""
    return [s.strip() for s in _SENTENCE_END.split(text) if s.strip()]


def split_clauses(text: str) -> list[str]:
    """An instruction → clauses (module docstring: sentence ends, then comma/and/then/subordinators)."""
    clauses: list[str] = []
    for sentence in split_sentences(text):
        # Tokens keep commas so a boundary can sit on one; the clause text keeps the original case.
        tokens = re.findall(r",|[^\s,]+", sentence)
        current: list[str] = []
        for i, tok in enumerate(tokens):
            low = tok.lower().strip("\"'()")
            is_boundary = False
            if current and (tok == "," or low in ("and", "then")):
                # Look at what follows the whole run of separators.
                ahead = [t.lower().strip("\"'()") for t in tokens[i:] if t != ","]
                # An introductory phrase without a verb ("At the top, turn left") stays with its clause.
                is_boundary = _opens_clause(ahead) and _has_predicate(current)
                prev = current[-1].lower() if current else ""
                if prev in (",", "and", "then"):
                    is_boundary = False  # already split at the run's first separator
            elif current and (low in SUBORDINATORS or low == "as"):
                ahead = [t.lower().strip("\"'()") for t in tokens[i:] if t != ","]
                is_boundary = _subordinate_follows(ahead) and (low != "as" or ahead[1:3] == ["soon", "as"])
            if is_boundary:
                _flush(current, clauses)
                current = []
                if tok == ",":
                    continue
            current.append(tok)
        _flush(current, clauses)
    return clauses


def _flush(tokens: list[str], out: list[str]) -> None:
    """Close a clause: drop leading/trailing separators ("and then", commas); keep it if words remain."""
    while tokens and tokens[0].lower() in (",", "and", "then"):
        tokens = tokens[1:]
    while tokens and tokens[-1].lower() in (",", "and", "then"):
        tokens = tokens[:-1]
    text = " ".join(tokens).replace(" ,", ",").strip()
    if _words(text):
        out.append(text)


# ----------------------------------------------------------------------------------- rules
def _head_verb(words: Sequence[str]) -> str | None:
    """The first verb of the clause (skipping subjects, connectors, subordinators, auxiliaries, adverbs)."""
    for w in words:
        if w in CLAUSE_VERBS:
            return w
    return None


def _followed_by_noun(words: Sequence[str], start: int, nouns: frozenset[str], max_mods: int = 2) -> bool:
    """Whether words[start:] is a noun phrase [determiner] [≤ max_mods modifiers] HEAD with HEAD in `nouns`.

    The head is the phrase's last word before a function word, so "the kitchen island" is an island and
    "the bedroom across the hall" a bedroom.
    """
    j = start
    if j < len(words) and words[j] in DETERMINERS:
        j += 1
    phrase: list[str] = []
    while j < len(words) and words[j] not in FUNCTION_WORDS and len(phrase) <= max_mods:
        if words[j] in DETERMINERS or (words[j] in CLAUSE_VERBS and words[j] not in nouns):  # "steps" is both
            break
        if words[j] in NOT_MODIFIERS and (j + 1 == len(words) or words[j + 1] == "of"):
            break  # "the left of the bathroom", "the end of the hall": a part, not a destination
        phrase.append(words[j])
        j += 1
    ends = j >= len(words) or words[j] in FUNCTION_WORDS or words[j] in CLAUSE_VERBS
    return bool(phrase) and ends and phrase[-1] in nouns


def _prep_then_noun(words: Sequence[str], preps: Iterable[str], nouns: frozenset[str]) -> bool:
    for prep in preps:
        p = prep.split()
        for i in range(len(words) - len(p) + 1):
            if list(words[i : i + len(p)]) == p and _followed_by_noun(words, i + len(p), nouns):
                return True
    return False


def _changes_region(words: Sequence[str]) -> bool:
    ws = list(words)
    if any(w in REGION_VERBS for w in ws):
        return True
    if "upstairs" in ws or "downstairs" in ws:
        return True
    if _prep_then_noun(ws, STAIR_LEADS, STAIR_NOUNS):  # "up the stairs", "climb the three steps"
        return True
    if _prep_then_noun(ws, CROSSING_PREPS, ROOM_NOUNS) or _prep_then_noun(ws, PASSAGE_PREPS, PASSAGE_NOUNS):
        return True
    for verb in ("reach", "reaching", "reaches", "arrive at", "arrive in", "arriving at", "get to", "getting to"):
        if _prep_then_noun(ws, (verb,), ROOM_NOUNS):
            return True
    for i, w in enumerate(ws[:-1]):  # "go inside", "step outside" with nothing after
        if w in MOTION_VERBS and ws[i + 1] in ("inside", "outside", "in", "out") and (
            i + 2 == len(ws) or ws[i + 2] not in ("of", "the", "a", "to")
        ):
            return True
    return False


def _changes_direction(words: Sequence[str]) -> bool:
    ws = list(words)
    if any(w in TURN_VERBS for w in ws):
        return True
    for i, w in enumerate(ws):
        # "make a left", "take the second right", "hang a sharp left": a turn named as a noun.
        if w in _forms("make", "take", "hang") | {"made", "took"}:
            window = ws[i + 1 : i + 4]
            for word in window:
                if word in ("left", "right", "u-turn"):
                    return True
                if word not in DETERMINERS and word not in TURN_MODIFIERS:
                    break
    for i, w in enumerate(ws[:-1]):
        if w in MOTION_VERBS and ws[i + 1] in ("left", "right", "around", "back"):
            # "go back" reverses heading; "walk around the table" is a move (a noun follows).
            if ws[i + 1] == "around" and i + 2 < len(ws) and ws[i + 2] in DETERMINERS:
                continue
            if ws[i + 1] == "back" and i + 2 < len(ws):
                continue
            return True
    return "u-turn" in ws


def classify_clause(clause: str) -> Primitive:
    """One clause → its primitive by the module's rules (first rule that fires wins)."""
    words = _words(clause)
    head = _head_verb(words)
    if head in HOLD_VERBS:
        return Primitive.SITUATION
    has_motion = any(w in MOTION_VERBS for w in words)
    if has_motion and _changes_region(words):
        return Primitive.CHANGE_REGION
    if _changes_direction(words):
        return Primitive.CHANGE_DIRECTION
    if has_motion:
        return Primitive.MOVE
    return Primitive.SITUATION
