"""A running list of what a reader had to skip: counted per kind, first few kept verbatim."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

MAX_MESSAGES_PER_KIND = 20


@dataclass
class Problems:
    counts: Counter = field(default_factory=Counter)
    messages: list[str] = field(default_factory=list)

    def add(self, kind: str, message: str) -> None:
        self.counts[kind] += 1
        if self.counts[kind] <= MAX_MESSAGES_PER_KIND:
            self.messages.append(message)
        elif self.counts[kind] == MAX_MESSAGES_PER_KIND + 1:
            self.messages.append(f"{kind}: further occurrences only counted")

    def __bool__(self) -> bool:
        return bool(self.counts)

    def summary(self) -> list[str]:
        """Messages plus one count line per kind (what `kerchief info` prints)."""
        totals = [f"{kind}: {n} total" for kind, n in sorted(self.counts.items())]
        return self.messages + totals
