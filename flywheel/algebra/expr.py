"""A small, safe expression language over episode fields (`--where`), parsed here and never eval()'d.

    expr  := term ('or' term)*          term := factor ('and' factor)*
    factor:= 'not' factor | compare     compare := sum [(== | != | < | <= | > | >=) sum
                                                     | ['not'] 'in' '[' literal, ... ']'
                                                     | ['not'] 'like' 'pattern']
    sum := product (('+' | '-') product)*          product := unary (('*' | '/') unary)*
    unary := '-'* operand               operand := literal | FIELD | '(' expr ')'
    literal := number | 'string' | "string" | true | false | null | unknown

`like` matches text against a shell-style pattern (`*`, `?`, `[...]`, case-sensitive, the whole text:
`source_file like '*/2026-12-1?/*'`); anything but text does not match it.
Arithmetic is over numbers only: with null, text or a boolean, or dividing by zero, it is null (and a
comparison with null is false), as a missing field is.
"""

from __future__ import annotations

import difflib
import fnmatch
import operator
import re
from collections.abc import Callable, Collection, Mapping
from dataclasses import dataclass
from typing import Any, Union

from flywheel.errors import UsageError

_TOKEN = re.compile(
    r"""\s*(?:
        (?P<number>\d+(?:\.\d*)?(?:[eE][-+]?\d+)?)
      | (?P<string>'(?:[^'\\]|\\.)*'|"(?:[^"\\]|\\.)*")
      | (?P<op>==|!=|<=|>=|<|>|=|\(|\)|\[|\]|,|\+|-|\*|/)
      | (?P<word>[A-Za-z_][A-Za-z0-9_.]*)
    )""",
    re.VERBOSE,
)
_KEYWORDS = {"and", "or", "not", "in", "like", "true", "false", "null", "unknown"}
_FIELD_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_.]*")
FIELD_NAME_RULE = ("letters, digits, _ and . (not starting with a digit, and none of "
                   f"{', '.join(sorted(_KEYWORDS))})")
_CONSTANTS = {"true": True, "false": False, "null": None, "unknown": None}
COMPARISONS: dict[str, Callable[[Any, Any], bool]] = {
    "==": operator.eq, "!=": operator.ne, "<": operator.lt, "<=": operator.le, ">": operator.gt, ">=": operator.ge,
}
PRECEDENCE = {"+": 1, "-": 1, "*": 2, "/": 2}


_ESCAPE = re.compile(r"\\(x[0-9a-fA-F]{2}|.)", re.DOTALL)
_ESCAPES = {"n": "\n", "t": "\t", "r": "\r"}


def _unescaped(match: re.Match) -> str:
    """A string literal's escape as the listings write control characters (\\n, \\t, \\r, \\x1b); any other
    escaped character stands for itself (\\' \\" \\\\)."""
    code = match.group(1)
    return chr(int(code[1:], 16)) if len(code) == 3 else _ESCAPES.get(code, code)


def is_field_name(name: str) -> bool:
    """Whether an expression can name `name` as a field: letters, digits, _ and ., not starting with a digit,
    and not one of the language's words."""
    return bool(_FIELD_NAME.fullmatch(name)) and name not in _KEYWORDS


@dataclass(frozen=True)
class Literal:
    value: Any


@dataclass(frozen=True)
class Field:
    name: str


@dataclass(frozen=True)
class Compare:
    op: str
    left: Node
    right: Node


@dataclass(frozen=True)
class Arith:
    op: str  # + - * /
    left: Node
    right: Node


@dataclass(frozen=True)
class Member:
    item: Node
    options: tuple[Any, ...]
    negated: bool = False


@dataclass(frozen=True)
class Like:
    item: Node
    pattern: str
    negated: bool = False


@dataclass(frozen=True)
class Not:
    operand: Node


@dataclass(frozen=True)
class Bool:
    op: str  # and | or
    operands: tuple[Node, ...]


Node = Union[Literal, Field, Arith, Compare, Member, Like, Not, Bool]


def _tokens(text: str) -> list[tuple[str, Any, int]]:
    found, position = [], 0
    while position < len(text):
        if text[position:].strip() == "":
            break
        match = _TOKEN.match(text, position)
        if match is None:
            raise UsageError(f"--where {text!r}: unexpected character {text[position:].strip()[0]!r} at {position}")
        kind = match.lastgroup
        raw = match.group(kind)
        start = match.start(kind)
        if kind == "number":
            found.append(("literal", float(raw) if any(c in raw for c in ".eE") else int(raw), start))
        elif kind == "string":
            found.append(("literal", _ESCAPE.sub(_unescaped, raw[1:-1]), start))
        elif kind == "word" and raw in _CONSTANTS:
            found.append(("literal", _CONSTANTS[raw], start))
        elif kind == "word" and raw in _KEYWORDS:
            found.append(("keyword", raw, start))
        elif kind == "word":
            found.append(("field", raw, start))
        else:
            found.append(("op", "==" if raw == "=" else raw, start))
        position = match.end()
    return found


MAX_NESTING = 100  # far beyond a hand-written query, well inside Python's recursion limit


class _Parser:
    def __init__(self, text: str) -> None:
        self.text = text
        self.tokens = _tokens(text)
        self.at = 0
        self.depth = 0  # open parentheses and `not`s: the parser recurses once for each
        self.operations = 0  # + - * / so far

    def nested(self, parse: Callable[[], Node]) -> Node:
        if self.depth >= MAX_NESTING:
            raise UsageError(f"--where: the expression nests parentheses and 'not' more than {MAX_NESTING} deep "
                             f"(at {self.tokens[self.at][2]}); write it flatter")
        self.depth += 1
        try:
            return parse()
        finally:
            self.depth -= 1

    def fail(self, expected: str) -> UsageError:
        if self.at < len(self.tokens):
            _, value, position = self.tokens[self.at]
            return UsageError(f"--where {self.text!r}: expected {expected} at {position}, found {value!r}")
        return UsageError(f"--where {self.text!r}: expected {expected} at the end")

    def peek(self, kind: str, value: Any = None) -> bool:
        if self.at >= len(self.tokens):
            return False
        token_kind, token_value, _ = self.tokens[self.at]
        return token_kind == kind and (value is None or token_value == value)

    def take(self, kind: str, value: Any = None, expected: str = "") -> Any:
        if not self.peek(kind, value):
            raise self.fail(expected or repr(value) or kind)
        self.at += 1
        return self.tokens[self.at - 1][1]

    def parse(self) -> Node:
        if not self.tokens:
            raise UsageError("--where: empty expression; e.g. --where \"success == true and length > 30\"")
        node = self.disjunction()
        if self.at != len(self.tokens):
            raise self.fail("'and', 'or' or the end")
        return node

    def disjunction(self) -> Node:
        operands = [self.conjunction()]
        while self.peek("keyword", "or"):
            self.at += 1
            operands.append(self.conjunction())
        return operands[0] if len(operands) == 1 else Bool("or", tuple(operands))

    def conjunction(self) -> Node:
        operands = [self.negation()]
        while self.peek("keyword", "and"):
            self.at += 1
            operands.append(self.negation())
        return operands[0] if len(operands) == 1 else Bool("and", tuple(operands))

    def negation(self) -> Node:
        if self.peek("keyword", "not"):
            self.at += 1
            return Not(self.nested(self.negation))
        return self.comparison()

    def comparison(self) -> Node:
        left = self.arithmetic()
        if self.at < len(self.tokens) and self.tokens[self.at][0] == "op" and self.tokens[self.at][1] in COMPARISONS:
            op = self.take("op")
            return Compare(op, left, self.arithmetic())
        negated = False
        if self.peek("keyword", "not") and self.at + 1 < len(self.tokens) and self.tokens[self.at + 1][1] in ("in", "like"):
            self.at += 1
            negated = True
        if self.peek("keyword", "in"):
            self.at += 1
            return Member(left, self.options(), negated)
        if self.peek("keyword", "like"):
            self.at += 1
            if not (self.peek("literal") and isinstance(self.tokens[self.at][1], str)):
                raise self.fail("a quoted pattern after 'like', e.g. 'blob*'")
            return Like(left, self.take("literal"), negated)
        if negated:
            raise self.fail("'in' or 'like'")
        return left

    def arithmetic(self) -> Node:
        """Operands (each with its unary minus signs) joined by + - * /, the usual precedence, left to right.
        Built with two stacks in one method rather than a method per precedence level: each method is a Python
        frame for every parenthesis, and a hundred parentheses (MAX_NESTING) must stay inside the recursion
        limit."""
        operands: list[Node] = []
        operators: list[str] = []
        while True:
            negations = 0
            while self.peek("op", "-"):
                self.at += 1
                negations += 1
            node = self.operand()
            for _ in range(negations):  # a negative number is a literal, as it is written
                node = (Literal(-node.value) if isinstance(node, Literal) and _is_number(node.value)
                        else Arith("-", Literal(0), node))
            operands.append(node)
            if not (self.at < len(self.tokens) and self.tokens[self.at][0] == "op"
                    and self.tokens[self.at][1] in PRECEDENCE):
                break
            op = self.take("op")
            while operators and PRECEDENCE[operators[-1]] >= PRECEDENCE[op]:
                right = operands.pop()
                operands.append(Arith(operators.pop(), operands.pop(), right))
            operators.append(op)
            self.operations += 1
            if self.operations > MAX_NESTING:  # evaluating a chain recurses once per operation
                raise UsageError(f"--where: the expression computes more than {MAX_NESTING} operations; "
                                 "write it shorter")
        while operators:
            right = operands.pop()
            operands.append(Arith(operators.pop(), operands.pop(), right))
        return operands[0]

    def options(self) -> tuple[Any, ...]:
        closing = {"[": "]", "(": ")"}
        if not (self.peek("op", "[") or self.peek("op", "(")):
            raise self.fail("'[' starting a list")
        close = closing[self.take("op")]
        values = []
        while True:
            negative = self.peek("op", "-")
            self.at += negative
            value = self.take("literal", expected="a literal in the list")
            if negative and not _is_number(value):
                raise UsageError(f"--where {self.text!r}: expected a number after '-' at "
                                 f"{self.tokens[self.at - 1][2]}, found {value!r}")
            values.append(-value if negative else value)
            if self.peek("op", ","):
                self.at += 1
                continue
            self.take("op", close, expected=repr(close))
            return tuple(values)

    def operand(self) -> Node:
        if self.peek("literal"):
            return Literal(self.take("literal"))
        if self.peek("field"):
            return Field(self.take("field"))
        if self.peek("op", "("):
            self.at += 1
            node = self.nested(self.disjunction)
            self.take("op", ")", expected="')'")
            return node
        raise self.fail("a field, a literal or '('")


def parse(text: str) -> Node:
    """Parse an expression; raises UsageError naming the position of the first problem."""
    return _Parser(text).parse()


def fields(node: Node) -> set[str]:
    """Every field name the expression reads."""
    if isinstance(node, Field):
        return {node.name}
    return set().union(*(fields(child) for child in _children(node)))


def _children(node: Node) -> tuple[Node, ...]:
    if isinstance(node, (Compare, Arith)):
        return node.left, node.right
    if isinstance(node, (Member, Like)):
        return (node.item,)
    if isinstance(node, Not):
        return (node.operand,)
    return node.operands if isinstance(node, Bool) else ()


def unknown_field(name: str, known: Collection[str], *, quotable: bool = False) -> str:
    """'unknown field ...', the nearest known field (or constant) where one is near, and the known fields.

    `quotable`: the name stood where a value may stand, so a word meant as text gets the hint to quote it.
    """
    hint = ""
    if near := difflib.get_close_matches(name, sorted(known), n=1, cutoff=0.75):
        hint = f" (did you mean {near[0]!r}?)"
    elif quotable and (near := difflib.get_close_matches(name.lower(), sorted(_CONSTANTS), n=1, cutoff=0.75)):
        hint = f" (did you mean {near[0]}?)"
    elif quotable:
        hint = f" (text needs quotes: '{name}')"
    return f"unknown field {name!r}{hint}; known fields: {', '.join(sorted(known))}"


def check_fields(node: Node, known: Collection[str], *, text: str) -> None:
    """Refuse unknown fields, naming the nearest known one and listing them all."""
    unknown = sorted(fields(node) - set(known))
    if unknown:
        raise UsageError(f"--where {text!r}: {unknown_field(unknown[0], known, quotable=True)}")


def evaluate(node: Node, row: Mapping[str, Any]) -> Any:
    """The value of `node` for one episode's fields (missing fields read as null)."""
    if isinstance(node, Literal):
        return node.value
    if isinstance(node, Field):
        return row.get(node.name)
    if isinstance(node, Not):
        return not _truth(evaluate(node.operand, row))
    if isinstance(node, Bool):
        results = (_truth(evaluate(o, row)) for o in node.operands)
        return all(results) if node.op == "and" else any(results)
    if isinstance(node, Member):
        value = evaluate(node.item, row)
        return any(_equal(value, option) for option in node.options) != node.negated
    if isinstance(node, Like):
        value = evaluate(node.item, row)
        return (isinstance(value, str) and fnmatch.fnmatchcase(value, node.pattern)) != node.negated
    left, right = evaluate(node.left, row), evaluate(node.right, row)
    if isinstance(node, Arith):
        return _arithmetic(node.op, left, right)
    if node.op in ("==", "!="):
        return _equal(left, right) == (node.op == "==")
    if isinstance(left, bool) or isinstance(right, bool):  # true and false have no order
        return False
    try:
        return bool(COMPARISONS[node.op](left, right))
    except TypeError:  # null or mixed types do not order: the comparison is simply false
        return False


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _arithmetic(op: str, left: Any, right: Any) -> Any:
    """Numbers only; anything else, or a division by zero, is null."""
    if not (_is_number(left) and _is_number(right)):
        return None
    if op == "/":
        return left / right if right != 0 else None
    return left + right if op == "+" else left - right if op == "-" else left * right


def _equal(left: Any, right: Any) -> bool:
    """Equality where true is not 1 and false is not 0."""
    if isinstance(left, bool) != isinstance(right, bool):
        return False
    return left == right


def _truth(value: Any) -> bool:
    return value is True or (not isinstance(value, bool) and value is not None and bool(value))


KIND_WORDS = {"boolean": "true, false or unknown", "number": "a number", "text": "text (quote it)"}


def _kind_of(value: Any) -> str:
    return "boolean" if isinstance(value, bool) else "number" if isinstance(value, (int, float)) else "text"


def _compared(node: Node) -> list[tuple[str, Any]]:
    """Every (field, literal) the expression compares directly, `in` lists included."""
    if isinstance(node, Compare):
        pairs = [(node.left.name, node.right.value)] if isinstance(node.left, Field) and isinstance(node.right, Literal) \
            else [(node.right.name, node.left.value)] if isinstance(node.right, Field) and isinstance(node.left, Literal) \
            else []
        return pairs + _compared(node.left) + _compared(node.right)
    if isinstance(node, Member):
        return [(node.item.name, option) for option in node.options] if isinstance(node.item, Field) else []
    if isinstance(node, Like):
        return [(node.item.name, node.pattern)] if isinstance(node.item, Field) else []
    if isinstance(node, Not):
        return _compared(node.operand)
    if isinstance(node, Bool):
        return [pair for operand in node.operands for pair in _compared(operand)]
    return []


def _computed(node: Node) -> set[str]:
    """Every field the expression computes with (`+ - * /`)."""
    if isinstance(node, Arith):
        return fields(node)
    return set().union(*(_computed(child) for child in _children(node)))


def check_kinds(node: Node, kinds: Mapping[str, str], *, text: str) -> None:
    """Refuse a literal that a field of known kind (`KIND_WORDS`) never holds: `success == "yes"` matches no
    episode, which is a typo, not a query; and arithmetic on a field that is never a number."""
    for name in sorted(_computed(node)):
        if kinds.get(name, "number") != "number":
            raise UsageError(f"--where {text!r}: {name} is {KIND_WORDS[kinds[name]]}, not a number to compute with")
    for name, value in _compared(node):
        kind = kinds.get(name)
        if kind is not None and value is not None and _kind_of(value) != kind:
            spelled = str(value).lower() if isinstance(value, bool) else repr(value)  # as the language writes it
            raise UsageError(f"--where {text!r}: {name} is {KIND_WORDS[kind]}, never {spelled}")


def compile_where(text: str, known: Collection[str], kinds: Mapping[str, str] | None = None,
                  ) -> Callable[[Mapping[str, Any]], bool]:
    """Parse, check fields (and the literals compared with fields of known kind) and return a predicate over
    episode rows."""
    node = parse(text)
    check_fields(node, known, text=text)
    check_kinds(node, kinds or {}, text=text)
    return lambda row: _truth(evaluate(node, row))
