"""Header stamps that cannot be aligned with the others: unfilled (0), or from a clock set apart.

Features stamped by their messages' headers are aligned in header time. That is right when every driver
stamps from one clock, even one far from the recorder's (a bag replayed and recorded again, simulated
time): what matters is that the topics agree. A driver that leaves its stamps at 0, or one on a machine
whose clock is seconds off, would otherwise put its samples seconds away from the rest, and the import
would end in "no frame where every mapped feature has a sample", or pair frames seconds apart.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from flywheel.errors import InvalidDatasetError



@dataclass(frozen=True)
class _FirstStamp:
    offset: int  # the stamp the aligner uses minus the recording's log time, ns (0 when stamped by log time)
    stamp: int
    feature: str
    by_header: bool


@dataclass
class HeaderClocks:
    """Per topic, how far its first message's stamp (header, or log time) is from the recording's log time."""

    tolerance_s: float = 1.0  # header-to-recording delays differ by milliseconds; a second apart is a clock
    first: dict[str, _FirstStamp] = field(default_factory=dict)

    def observe(self, topic: str, feature: str, *, stamp: int, log_ns: int, by_header: bool) -> None:
        """Note a topic's first stamp (the rest of its messages keep to the same clock)."""
        if topic not in self.first:
            self.first[topic] = _FirstStamp(stamp - log_ns, stamp, feature, by_header)

    def check(self, path) -> None:
        """Raise when the topics' clocks disagree by more than delays could explain; called once every topic
        has a sample (before the first frame), and when no frame came at all."""
        offsets = sorted(first.offset for first in self.first.values())
        if len(offsets) < 2 or offsets[-1] - offsets[0] <= self.tolerance_s * 1e9:
            return
        zero = next((topic for topic, first in self.first.items() if first.by_header and first.stamp == 0), None)
        if zero is not None:
            raise InvalidDatasetError(f"{path}: topic {zero}: header stamps are 0 (its driver does not fill them): "
                                      f"{_fix([self.first[zero].feature])}")
        middle = offsets[len(offsets) // 2]
        odd = max(self.first, key=lambda topic: abs(self.first[topic].offset - middle))
        others = {topic: first for topic, first in self.first.items() if topic != odd}
        reference = sorted(first.offset for first in others.values())[len(others) // 2]
        apart = (self.first[odd].offset - reference) / 1e9
        if not self.first[odd].by_header:  # the recorder's clock is the odd one out: the headers agree elsewhere
            stamped = sorted(topic for topic, first in others.items() if first.by_header)
            raise InvalidDatasetError(
                f"{path}: the header stamps of {', '.join(stamped)} are {-apart:+.3f} s off the recording's times, "
                f"by which topic {odd} (no header stamp used) is aligned (a bag played back and recorded again?): "
                f"{_fix(sorted({others[topic].feature for topic in stamped}))}")
        compared = "the other topics" if len(others) > 1 else f"topic {next(iter(others))}"
        raise InvalidDatasetError(
            f"{path}: topic {odd}: header stamps are {apart:+.3f} s off those of {compared} (measured against "
            "the recording's times; a machine whose clock is not synchronised?): synchronise the clocks, or "
            f"{_fix([self.first[odd].feature])} (or, for a driver that publishes its stamped messages that late, "
            f"raise clock_tolerance above {self.tolerance_s:g} s)")


def _fix(features: list[str]) -> str:
    return f'set stamp = "log" for {"feature" if len(features) == 1 else "features"} {", ".join(features)} in the mapping'
