import re

import pytest
from hypothesis import given
from hypothesis import strategies as st

from flywheel.algebra.expr import (Arith, Bool, Compare, Field, Like, Literal, Member, Not, compile_where, evaluate,
                                   is_field_name, parse)
from flywheel.errors import UsageError

FIELDS = ["success", "length", "object", "mode", "seed"]
literals = st.one_of(st.booleans(), st.none(), st.integers(-1000, 1000),
                     st.text(alphabet="abcxyz _-", max_size=6))
rows = st.fixed_dictionaries({
    "success": st.one_of(st.booleans(), st.none()), "length": st.integers(0, 100),
    "object": st.sampled_from(["mug", "duck", "box", "blob260", "b?x", None]), "mode": st.sampled_from(["teleop", "policy"]),
    "seed": st.integers(0, 5),
})


def render(value) -> str:
    if value is True:
        return "true"
    if value is False:
        return "false"
    if value is None:
        return "null"
    if isinstance(value, str):
        return "'" + value.replace("\\", "\\\\").replace("'", "\\'") + "'"
    return str(value)


def exprs():
    leaf = st.one_of(
        st.builds(lambda f, op, v: (f"{f} {op} {render(v)}", Compare(op, Field(f), Literal(v))),
                  st.sampled_from(FIELDS), st.sampled_from(["==", "!=", "<", "<=", ">", ">="]), literals),
        st.builds(lambda f, vs, neg: (f"{f} {'not in' if neg else 'in'} [{', '.join(map(render, vs))}]",
                                      Member(Field(f), tuple(vs), neg)),
                  st.sampled_from(FIELDS), st.lists(literals, min_size=1, max_size=3), st.booleans()),
        st.builds(lambda f, pattern, neg: (f"{f} {'not like' if neg else 'like'} {render(pattern)}",
                                           Like(Field(f), pattern, neg)),
                  st.sampled_from(FIELDS), st.text(alphabet="bmoxu*?[]!'\\", max_size=5), st.booleans()),
    )

    def extend(children):
        return st.one_of(
            st.builds(lambda a: (f"not ({a[0]})", Not(a[1])), children),
            st.builds(lambda a, b, op: (f"({a[0]}) {op} ({b[0]})", Bool(op, (a[1], b[1]))), children, children,
                      st.sampled_from(["and", "or"])),
        )

    return st.recursive(leaf, extend, max_leaves=8)


def reference(node, row):
    """An independent evaluator over the AST, for comparison."""
    if isinstance(node, Compare):
        left, right = row.get(node.left.name), node.right.value
        if node.op in ("==", "!="):
            equal = type(left) is type(right) or (not isinstance(left, bool) and not isinstance(right, bool)
                                                   and isinstance(left, (int, float)) and isinstance(right, (int, float)))
            equal = equal and left == right
            return equal if node.op == "==" else not equal
        if isinstance(left, bool) or isinstance(right, bool):
            return False
        try:
            return {"<": left < right, "<=": left <= right, ">": left > right, ">=": left >= right}[node.op]
        except TypeError:
            return False
    if isinstance(node, Member):
        found = any(reference(Compare("==", node.item, Literal(option)), row) for option in node.options)
        return found != node.negated
    if isinstance(node, Like):
        value = row.get(node.item.name)
        return (isinstance(value, str) and _shell_pattern(node.pattern).fullmatch(value) is not None) != node.negated
    if isinstance(node, Not):
        return not reference(node.operand, row)
    results = [reference(child, row) for child in node.operands]
    return all(results) if node.op == "and" else any(results)


def _shell_pattern(pattern: str) -> re.Pattern:
    """A shell pattern as a regular expression, written here apart from fnmatch: * any text, ? one character,
    [...] a set ([!...] its complement; no ranges: the patterns drawn hold no '-'), a '[' that no ']' closes
    stands for itself."""
    parts, at = [], 0
    while at < len(pattern):
        char = pattern[at]
        first = at + 1 + (pattern[at + 1:at + 2] == "!")  # a ']' first in the set is a member, not its end
        close = pattern.find("]", first + (pattern[first:first + 1] == "]"))
        if char == "*":
            parts.append(".*")
        elif char == "?":
            parts.append(".")
        elif char == "[" and close != -1:
            inner = pattern[at + 1:close]
            negate = inner.startswith("!")
            parts.append("[" + ("^" if negate else "") + re.escape(inner[negate:]) + "]")
            at = close
        else:
            parts.append(re.escape(char))
        at += 1
    return re.compile("".join(parts), re.DOTALL)


@given(pair=exprs())
def test_rendered_expressions_parse_back_to_the_same_tree(pair):
    text, tree = pair
    assert parse(text) == tree


@given(pair=exprs(), row=rows)
def test_evaluation_matches_an_independent_evaluator(pair, row):
    text, tree = pair
    assert compile_where(text, FIELDS)(row) == reference(tree, row)


@pytest.mark.parametrize("text", ["", "success ==", "length > > 3", "(success", "object in mug", "foo(1)",
                                  "length = = 2", "__import__('os')", "length > 3 extra", "a not 3",
                                  "object like", "object like 3", "object like mug", "object not like", "like 'a'"])
def test_malformed_expressions_are_refused_with_a_position(text):
    with pytest.raises(UsageError) as caught:
        compile_where(text, FIELDS + ["a", "foo"])
    assert "--where" in str(caught.value)


@pytest.mark.parametrize("depth, wrap", [(5000, lambda inner, n: "(" * n + inner + ")" * n),
                                         (5000, lambda inner, n: "not " * n + inner)])
def test_deep_nesting_is_refused_in_one_line_and_a_hundred_levels_parse(depth, wrap):
    with pytest.raises(UsageError, match="nests parentheses and 'not' more than 100 deep"):  # was a RecursionError
        compile_where(wrap("length > 3", depth), FIELDS)
    matches = compile_where(wrap("length > 3", 100), FIELDS)
    assert matches({"length": 4}) is True


def test_unknown_fields_list_the_known_ones():
    with pytest.raises(UsageError, match="unknown field 'sucess' \\(did you mean 'success'\\?\\); known fields: "
                                         "length, mode, object, seed, success"):
        compile_where("sucess == true", FIELDS)


@pytest.mark.parametrize("text, hint", [
    ("mode == teleop", "(text needs quotes: 'teleop')"),  # a value written without quotes reads as a field
    ("success == tru", "(did you mean true?)"),
    ("success == False", "(did you mean false?)"),
    ("lenght > 3", "(did you mean 'length'?)"),
])
def test_an_unknown_name_gets_the_hint_it_most_likely_needs(text, hint):
    with pytest.raises(UsageError) as refused:
        compile_where(text, FIELDS)
    assert hint in str(refused.value) and str(refused.value).endswith("known fields: length, mode, object, seed, success")


@pytest.mark.parametrize("text, message", [
    ('success == "yes"', "success is true, false or unknown, never 'yes'"),
    ("success in [true, 'no']", "success is true, false or unknown, never 'no'"),
    ("length > '3'", "length is a number, never '3'"),
    ("mode == 3", "mode is text (quote it), never 3"),
    ("not (1.5 == mode)", "mode is text (quote it), never 1.5"),
    ("seed >= 2 and object == true", "object is text (quote it), never true"),
    ("length == false", "length is a number, never false"),
    ("seed like '1*'", "seed is a number, never '1*'"),
])
def test_a_literal_a_standard_field_never_holds_is_refused(text, message):
    kinds = {"success": "boolean", "length": "number", "seed": "number", "mode": "text", "object": "text"}
    with pytest.raises(UsageError) as caught:
        compile_where(text, FIELDS, kinds)
    assert str(caught.value) == f"--where {text!r}: {message}"


def test_literals_of_the_fields_kind_or_null_pass_the_kind_check():
    kinds = {"success": "boolean", "length": "number", "seed": "number", "mode": "text", "object": "text"}
    keep = compile_where("success == unknown or (length > 2.5 and mode in ['teleop', null] and 3 < seed)", FIELDS,
                         kinds)
    assert keep({"success": None}) and keep({"length": 3, "mode": "teleop", "seed": 4})
    assert not keep({"success": True, "length": 3, "mode": "teleop", "seed": 2})


def test_like_matches_the_whole_text_and_nothing_else():
    matches = compile_where("object like 'blob*' and source_file not like '*/2026-12-1?/*'", FIELDS + ["source_file"])
    assert matches({"object": "blob260", "source_file": "/data/2026-12-20/run.mcap"})
    assert not matches({"object": "blob260", "source_file": "/data/2026-12-14/run.mcap"})
    assert not matches({"object": "a_blob", "source_file": "x"})  # the whole text, not a part of it
    assert not matches({"object": "Blob1", "source_file": "x"})  # case counts, as in the listing
    assert not compile_where("seed like '1*'", FIELDS)({"seed": 12})  # a number is not text
    assert compile_where("object not like '*'", FIELDS)({})  # a missing field matches no pattern


def test_true_is_not_one_and_missing_fields_are_null():
    assert not evaluate(parse("seed == true"), {"seed": 1})
    assert evaluate(parse("object == null"), {})
    assert evaluate(parse("length >= 30 and task == 'pick'"), {"length": 30, "task": "pick"})
    assert not evaluate(parse("length > 'x'"), {"length": 3})


@given(st.text(max_size=8))
def test_a_name_fit_for_a_field_is_one_an_expression_can_name(name):
    try:
        node = parse(f"{name} == 1")
    except UsageError:
        node = None
    named = isinstance(node, Compare) and node.left == Field(name)
    assert is_field_name(name) == named


@given(st.text(max_size=12))
def test_a_task_written_as_the_listing_shows_it_is_matched(task):
    from flywheel.cli.formatting import one_line

    written = one_line(task.replace("\\", "\\\\").replace('"', '\\"'))  # the listing's escapes, quotes escaped
    assert evaluate(parse(f'task == "{written}"'), {"task": task})


def arithmetic():
    """(text, tree) of arithmetic over `length`, `seed` and small numbers, every operation parenthesised."""
    leaf = st.one_of(
        st.builds(lambda f: (f, Field(f)), st.sampled_from(["length", "seed", "object"])),
        st.builds(lambda n: (str(n) if n >= 0 else f"({n})", Literal(n)), st.integers(-20, 20)),
    )

    def extend(children):
        return st.builds(lambda a, b, op: (f"({a[0]} {op} {b[0]})", Arith(op, a[1], b[1])), children, children,
                         st.sampled_from(["+", "-", "*", "/"]))

    return st.recursive(leaf, extend, max_leaves=6)


def computed(node, row):
    """An independent evaluator of arithmetic: numbers only, else (and on division by zero) None."""
    if isinstance(node, Literal):
        return node.value
    if isinstance(node, Field):
        return row.get(node.name)
    left, right = computed(node.left, row), computed(node.right, row)
    if any(v is None or isinstance(v, (bool, str)) for v in (left, right)) or (node.op == "/" and right == 0):
        return None
    return {"+": left + right, "-": left - right, "*": left * right, "/": left / right if right else None}[node.op]


@given(pair=arithmetic(), bound=st.integers(-50, 50), row=rows)
def test_arithmetic_parses_back_and_compares_as_an_independent_evaluator_computes(pair, bound, row):
    text, tree = pair
    assert parse(f"{text} > {bound}") == Compare(">", tree, Literal(bound))
    value = computed(tree, row)
    expected = isinstance(value, (int, float)) and not isinstance(value, bool) and value > bound  # text: no order
    assert compile_where(f"{text} > {bound}", FIELDS)(row) is expected


@pytest.mark.parametrize("text, row, expected", [
    ("length - 3 * 2 > 3", {"length": 10}, True),  # * before -: 10 - 6 = 4
    ("length - 3 - 2 == 5", {"length": 10}, True),  # left to right: (10 - 3) - 2
    ("length / 30 >= 2", {"length": 60}, True),
    ("-length < -5", {"length": 10}, True),
    ("length / seed > 0", {"length": 10, "seed": 0}, False),  # a division by zero is null
    ("seed in [-1, 2]", {"seed": -1}, True),
])
def test_arithmetic_follows_the_usual_precedence_and_null_rules(text, row, expected):
    assert compile_where(text, FIELDS)(row) is expected


def test_arithmetic_on_a_field_that_is_never_a_number_is_refused():
    from flywheel.episode_meta import FIELD_KINDS

    with pytest.raises(UsageError, match=r"--where 'success \+ 1 > 0': success is true, false or unknown, not a "
                                         r"number to compute with"):
        compile_where("success + 1 > 0", FIELDS, FIELD_KINDS)
    with pytest.raises(UsageError, match=r"expected a number after '-' at 12, found 'mug'"):
        compile_where("object in [-'mug']", FIELDS)
    assert compile_where("length * 2 > 10", FIELDS, FIELD_KINDS)({"length": 6})


def test_a_chain_of_more_than_a_hundred_operations_is_refused_in_one_line():
    """Evaluating a chain recurses once per operation (and a hundred parentheses around arithmetic still parse
    inside the recursion limit, `test_deep_nesting...`)."""
    with pytest.raises(UsageError, match=r"^--where: the expression computes more than 100 operations"):
        compile_where(" + ".join(["length"] * 102) + " > 3", FIELDS)
    assert compile_where(" + ".join(["length"] * 101) + " > 100", FIELDS)({"length": 1}) is True
    assert compile_where("(" * 100 + "- - length * 2" + ")" * 100 + " == 4", FIELDS)({"length": 2}) is True
