"""Tab. 7 over a corpus (Move-to-Anything, Appendix B.1): clauses per navigation primitive, by the rules or a chat model.

`analyse_instructions` splits every instruction into clauses (`navmem.data.pipelines.primitives.split_clauses`)
and counts each clause's primitive, as the rule-based classifier (`rule_classifier`) or a chat model
(`ChatPrimitiveClassifier`, any injected `complete(messages) -> str`) labels it; `format_table` prints
the counts beside Move-to-Anything's.
"""

from __future__ import annotations

import re
from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field

from navmem.data.pipelines.primitives import PRIMITIVES, SEED_TABLE7, Primitive, classify_clause, split_clauses
from navmem.errors import NavmemError

# ----------------------------------------------------------------------------------- analysis
ClauseClassifier = Callable[[Sequence[str]], list[Primitive]]


def rule_classifier(clauses: Sequence[str]) -> list[Primitive]:
    """The rule-based classifier over one instruction's clauses."""
    return [classify_clause(c) for c in clauses]


@dataclass
class PrimitiveStats:
    """Tab. 7 counts: clauses per primitive and instructions containing at least one of each."""

    instructions: int = 0
    clauses: Counter[Primitive] = field(default_factory=Counter)
    containing: Counter[Primitive] = field(default_factory=Counter)
    notes: Counter[str] = field(default_factory=Counter)  # e.g. chat replies that fell back to the rules

    @property
    def total_clauses(self) -> int:
        """All classified clauses."""
        return sum(self.clauses.values())

    def add(self, labels: Sequence[Primitive]) -> None:
        """Count one instruction's clause labels."""
        self.instructions += 1
        self.clauses.update(labels)
        self.containing.update(set(labels))


def analyse_instructions(texts: Iterable[str], classifier: ClauseClassifier = rule_classifier) -> PrimitiveStats:
    """Split every instruction into clauses and count the primitives (`classifier` labels one instruction)."""
    stats = PrimitiveStats()
    for text in texts:
        clauses = split_clauses(text)
        labels = classifier(clauses) if clauses else []
        if len(labels) != len(clauses):
            raise NavmemError(f"classifier returned {len(labels)} labels for {len(clauses)} clauses of {text!r}")
        stats.add(labels)
        notes = getattr(classifier, "take_notes", None)
        if callable(notes):
            stats.notes.update(notes())
    return stats


def format_table(stats: PrimitiveStats, source: str = "", classifier_name: str = "rules") -> str:
    """The Tab. 7 table as aligned text, with Move-to-Anything's shares beside ours for comparison."""
    total = stats.total_clauses
    seed_total = sum(SEED_TABLE7.values())
    head = f"{'primitive':<18}{'clauses':>10}{'share':>8}{'instructions':>14}{'share':>8}{'seed Tab.7':>12}"
    lines = [f"navigation primitives of {source or 'instructions'} (classifier: {classifier_name})",
             f"{stats.instructions} instructions, {total} clauses", "", head, "-" * len(head)]
    for p in PRIMITIVES:
        n, k = stats.clauses[p], stats.containing[p]
        share = 100.0 * n / total if total else 0.0
        ishare = 100.0 * k / stats.instructions if stats.instructions else 0.0
        seed = 100.0 * SEED_TABLE7[p] / seed_total
        lines.append(f"{p.value:<18}{n:>10}{share:>7.1f}%{k:>14}{ishare:>7.1f}%{seed:>11.1f}%")
    lines.append("-" * len(head))
    lines.append(f"{'total':<18}{total:>10}{100.0 if total else 0.0:>7.1f}%{stats.instructions:>14}")
    for note, count in sorted(stats.notes.items()):
        lines.append(f"note: {note}: {count}")
    return "\n".join(lines)


# ----------------------------------------------------------------------------------- chat model
ChatComplete = Callable[[list[dict]], str]

CHAT_SYSTEM_PROMPT = (
    "You classify the clauses of indoor navigation instructions (R2R / RxR) into four navigation "
    "primitives, by their functional semantics:\n"
    "- move: direct displacement without turning or crossing region boundaries (e.g. 'walk past the sofa').\n"
    "- situation: a pure contextual description without an explicit action request, or holding still "
    "(e.g. 'you will see a table on your left', 'wait in the doorway of the dining room').\n"
    "- change direction: an orientation change such as turning left/right without necessary displacement "
    "(e.g. 'turn left').\n"
    "- change region: crossing spatial boundaries or switching areas, e.g. entering or leaving rooms or "
    "floors (e.g. 'walk towards the bathroom', 'go up the stairs').\n"
    "Reply with exactly one line per clause, 'N: label', where label is one of: move, situation, "
    "change direction, change region. Nothing else."
)
_LABEL_LINE = re.compile(r"^\s*(\d+)\s*[:.)\-]\s*\**\s*(move|situation|change direction|change region)\b", re.I)


def chat_messages(instruction: str, clauses: Sequence[str]) -> list[dict]:
    """The chat request for one instruction: system definitions, then the numbered clauses."""
    listing = "\n".join(f"{i}. {c}" for i, c in enumerate(clauses, 1))
    user = f"Instruction: {instruction}\nClauses:\n{listing}"
    return [{"role": "system", "content": CHAT_SYSTEM_PROMPT}, {"role": "user", "content": user}]


def parse_chat_labels(reply: str, n: int) -> list[Primitive] | None:
    """'1: move\\n2: situation…' → labels for clauses 1..n, or None unless each appears exactly once."""
    found: dict[int, Primitive] = {}
    for line in str(reply).splitlines():
        m = _LABEL_LINE.match(line)
        if not m:
            continue
        index = int(m.group(1))
        if index in found or not 1 <= index <= n:
            return None
        found[index] = Primitive(m.group(2).lower())
    if sorted(found) != list(range(1, n + 1)):
        return None
    return [found[i] for i in range(1, n + 1)]


class ChatPrimitiveClassifier:
    """Label one instruction's clauses with a chat model; malformed replies fall back to the rules.

    `complete(messages) -> str` sends an OpenAI-style message list and returns the reply text (e.g.
    `navmem.data.chat`'s client). Each fallback is noted (`take_notes`) and shows under the table.
    `max_consecutive_failures` calls that raise in a row mean the endpoint is down: NavmemError.
    """

    def __init__(self, complete: ChatComplete, max_consecutive_failures: int = 3) -> None:
        """Wrap the completion callable."""
        self.complete = complete
        self.max_consecutive_failures = max_consecutive_failures
        self._failures = 0
        self._notes: Counter[str] = Counter()

    def __call__(self, clauses: Sequence[str]) -> list[Primitive]:
        """Labels for `clauses` (one instruction, in order)."""
        if not clauses:
            return []
        messages = chat_messages(" ".join(clauses), clauses)
        try:
            reply = self.complete(messages)
        except Exception as exc:  # any client error: count it, fall back, stop when the endpoint is dead
            self._failures += 1
            if self._failures >= self.max_consecutive_failures:
                raise NavmemError(
                    f"chat model failed {self._failures} times in a row (last error: {exc}); is the endpoint up?"
                ) from exc
            self._notes["chat call failed, rules used"] += 1
            return rule_classifier(clauses)
        self._failures = 0
        labels = parse_chat_labels(reply, len(clauses))
        if labels is None:
            self._notes["chat reply malformed, rules used"] += 1
            return rule_classifier(clauses)
        self._notes["clauses labelled by the chat model"] += len(labels)
        return labels

    def take_notes(self) -> Counter[str]:
        """Notes since the last call (the analysis folds them into `PrimitiveStats.notes`)."""
        notes, self._notes = self._notes, Counter()
        return notes
