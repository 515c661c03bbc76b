"""CasADi's C export of a controller's Functions: one CodeGenerator, `casadi_int` = int and
`casadi_real` = double set explicitly, internal symbols prefixed with the controller name.

CasADi 3.8 leaves five things that clash with our conventions (STYLE 4, 8), fixed here:
- a few math helpers (casadi_sq, casadi_fabs, ...) are emitted without `static`; they are
  prefixed by CASADI_PREFIX, but nothing outside the file needs them, so they become static;
- every generated function takes (arg, res, iw, w, mem) and many use none of iw, w, mem, which
  -Wextra reports as unused parameters; one diagnostic pragma silences exactly that warning
  in this file (GCC and clang both read it);
- it uses casadi_reals as truth values, `(a12?a3:0)`, `(!a12)`, `(a1&&a2)`: implicit
  conversions to bool that clang's -Wconversion reports; `a12!=0` says the same (NaN too is
  != 0);
- it does not include its own header, so -Wmissing-prototypes reports every function; the
  header is included;
- it exports NAME_casadi_version, which is NAME_version of a controller named NAME_casadi: two
  such controllers would not link into one program. It becomes NAME_casadi_version_numbers
  (no tail of it is a suffix of our API).

The role functions (regressor, constraint, E, ne_torque, omega: what `ahc verify` checks) go
into a file of their own, NAME_roles.c (`export(..., roles=True)`), which only verify compiles:
there the configuration functions (version, sizes) are dropped, the main file has them, and
the internal helpers are prefixed NAME_roles (static).

The step's stages (the main file) read and write their arguments unconditionally. CasADi's C
tests every argument and result pointer at each element it reads or writes (`arg[i] ? arg[i][k]
: 0`, `if (res[i] != 0) res[i][k] = ...`) so that a caller may pass NULL for what it does not
need; the controller's step always passes every one, so these tests are dead there (a test
and a branch for each of Panda ne's 346 reads and 352 writes, about 6 % of its step). Called
directly, NAME_law and NAME_law_tau need every pointer non-null (the header says so). The roles
keep CasADi's convention: verify passes NULL for outputs it does not read.

The stages also store each result as soon as it is computed (`early_stores`). CasADi writes a
result where its output instruction sits in the sorted algorithm, after the whole output before
it: mid's values (each link's W, its transform), which g uses too, are computed inside g's part
and stored only after it, so each stays live across the rest of g, and gcc spills them (Panda
le-online: 349 of its stores). Moving a store up to its value's assignment computes the same
expressions: CasADi reuses its variables, but not between that assignment and the store; its C
already interleaves the writes with the reads, so it assumes, as the controller does, that no
result overlaps an argument. The portable build's results are bit for bit the same; with
-ffp-contract=fast (native) gcc may fuse other products into multiply-adds, which moves results
by rounding (1e-16).

And they read each argument where it is used (`inline_inputs`): `a7=arg[6][3];` early, then a7
in a dozen places, keeps a7 live (spilled) across the function; `arg[6][3]` at each use is a
memory operand of the instruction that uses it. The same expressions again: nothing writes
the arguments. Both together: Panda le-online's step (paper's law, native) 4,261 -> 3,865
instructions (`ahc bench` counts, docs/benchmarks.md "Stop 23").

Third (`read_back`), a use of a value more than READ_BACK statements past its assignment reads
the result it was stored to, when it was: gcc would otherwise keep such a value twice, in the
result and in a spill slot, and a result read is a memory operand of the instruction that uses
it as a spill's reload is. Whether a value outlives the registers is gcc's to decide, so the
pass only guesses, by distance: nearer uses keep the register. The values that live long are
those of the forward pass that the inward pass and the adaptation vectors use again (Panda ne's
first stage held 147 values live on average against 16 registers), and many are results (98 of
the 388 that lived past 100 statements; harness.studies.pressure counts them). The stored value
is the one read (a double or float is stored exactly), and no other write reaches that result
(each is written once, and none overlaps an argument).
Panda ne (paper's law, native) 3,489 -> 3,372 instructions a step, chain32 20,247 -> 19,308
(callgrind, 200 states; READ_BACK 0 gives 3,399 and 19,320, 100 gives 3,383 and 19,506).

Fourth (`bottom_up`), the torque stage (`reductions`) is scheduled anew. It is the first stage's
opposite: about 340 arguments (theta_next, mid) folded into n torques by the inward pass.
CasADi's order, depth first from each result in turn, leaves the partial sums of one link live
while it starts the next; bottom-up list scheduling (from the results back, a statement once
every statement that reads it is placed, first the one that makes the fewest values live) lets
Panda's stage run in 16 variables where CasADi's needs 61 (a value takes the lowest variable
free). Torque stage, callgrind: Panda 568 -> 535 instructions, chain32 3,479 -> 3,129. On the
first stage, whose results are stored as they are computed, this order costs instructions
(Panda +27, chain32 +721), so that stage keeps CasADi's. The same statements, so the same
values. A result `read_back` reads is a value whose statement must stay after the result's
store: the scheduler keeps that order. Where a joint's placement is not exactly axis-aligned
(xarm7's rpy 1.5708, cos = -3.7e-6), a torque enters the next joint's through the placement,
and without that order the stage read the previous call's torque (verify: 2e-8 on xarm7, 5e-3
on a placement of 1.2 rad). export checks every stage for a result read before it is written.

`work_sizes(c, symbol)` reads the work sizes the exported C reports: CasADi 3.8's C keeps a
function's intermediates in locals (on the stack), so its NAME_law_work says sz_w = 0 where
Python's Function.sz_w() counts them (about 410 for Panda). With `avoid_stack` they would live
in the caller's w[] instead, but that step costs 15 % more instructions (callgrind, Panda ne
and le-online), so the state holds only what the exported C uses."""
from __future__ import annotations

import heapq
import re
import tempfile
from pathlib import Path

import casadi as ca

from .cformat import single_precision

_NON_STATIC_HELPER = re.compile(r"^(casadi_real|casadi_int|void|int) (casadi_\w+)\(", re.M)
# casadi_reals used as truth values: if_else (a12?a3:0), not (!a12), and (a1&&a2), or (a1||a2)
_REAL_CONDITION = re.compile(r"\((a\d+)\?")
_REAL_NOT = re.compile(r"\(!(a\d+)\)")
_REAL_LOGIC = re.compile(r"\((a\d+)(&&|\|\|)(a\d+)\)")
_VERSION_FN = "casadi_version"
VERSION_FN = "casadi_version_numbers"
_PRAGMA = ('#if defined(__GNUC__)\n'
           '/* CasADi passes (arg, res, iw, w, mem) to every function; not all use them. */\n'
           '#pragma GCC diagnostic ignored "-Wunused-parameter"\n'
           '#endif\n')


def options(name: str, real: str = "double") -> dict:
    """The CodeGenerator options: internal symbols become NAME_<id>; casadi_real is build.real."""
    return {"prefix": name, "casadi_int": "int", "casadi_real": real, "with_header": True}


_ARG_READ = re.compile(r"\barg\[(\d+)\]\? (arg\[\1\]\[\d+\]) : 0")
_RES_WRITE = re.compile(r"\bif \(res\[(\d+)\]!=0\) (res\[\1\]\[\d+\]=)")
_DENSE_NOTE = ("/* The step's stages read every argument and write every result: unlike CasADi's\n"
               " * usual convention, no pointer of arg or res may be NULL, and no result may\n"
               " * overlap an argument (results are written as soon as they are computed). */\n")


def dense_io(c: str) -> str:
    """CasADi's per-element NULL tests of arg and res removed (module docstring)."""
    c = _RES_WRITE.sub(r"\2", _ARG_READ.sub(r"\2", c))
    if re.search(r"\barg\[\d+\]\?|\bif \(res\[", c):
        raise AssertionError("CasADi's argument and result tests were not all removed")
    return c


# a stage's body: CasADi's signature, straight-line statements one a line, `return 0;`, `}`
_STAGE = re.compile(r"^static int \w+\(const casadi_real\*\* arg, casadi_real\*\* res, "
                    r"casadi_int\* iw, casadi_real\* w, int mem\) \{$")
_STATEMENT = re.compile(r"^  (a\d+|res\[\d+\]\[\d+\])=(.*);$")
_DECLARATION = re.compile(r"^  casadi_real (a\d+(?:, a\d+)*);$")
_READ = re.compile(r"^arg\[\d+\]\[\d+\]$")
_VARIABLE = re.compile(r"\b(a\d+)\b")
_RESULT = re.compile(r"\bres\[\d+\]\[\d+\]")


_COMMENT = re.compile(r"^/\* (\w+):\(")   # CasADi's line before a function: its name, signature


def _rewrite_stages(c: str, rewrite, only: frozenset | None = None) -> str:
    """c with the body of every stage function (or of those whose Function's name is in
    `only`) replaced by rewrite(its lines). The passes below hold for straight-line code only,
    so any other line in a body raises."""
    out, body, name = [], None, None
    for line in c.split("\n"):
        if body is None:
            out.append(line)
            body = [] if _STAGE.match(line) else None
            if body is not None:
                name = m.group(1) if len(out) > 1 and (m := _COMMENT.match(out[-2])) else None
        elif line == "}":
            out += (rewrite(body) if only is None or name in only else body) + [line]
            body = None
        elif _STATEMENT.match(line) or _DECLARATION.match(line) or line == "  return 0;":
            body.append(line)
        else:
            raise AssertionError(f"a line of CasADi's C this export cannot rewrite: {line!r}")
    if body is not None:
        raise AssertionError("a stage of CasADi's C has no closing brace")
    return "\n".join(out)


def early_stores(c: str) -> str:
    """Every `res[i][k]=aN;` of the stages moved up to just after the latest assignment of aN
    before it (module docstring); a store of a variable not assigned before it stays."""
    return _rewrite_stages(c, _early)


def _early(body: list[str]) -> list[str]:
    after: list[list[str]] = [[] for _ in body]      # the stores moved behind line i
    kept, last = [True] * len(body), {}             # variable -> line of its latest assignment
    for i, line in enumerate(body):
        if m := _STATEMENT.match(line):
            lhs, rhs = m.groups()
            if lhs[0] == "a":
                last[lhs] = i
            elif rhs in last:
                after[last[rhs]].append(line)
                kept[i] = False
    return [x for i, line in enumerate(body) for x in ([line] if kept[i] else []) + after[i]]


def inline_inputs(c: str) -> str:
    """The stages' `aN=arg[i][k];` dropped and arg[i][k] read where aN was, until aN is
    assigned again (module docstring); each stage declares the variables it still uses."""
    return _rewrite_stages(c, _inlined)


def _inlined(lines: list[str]) -> list[str]:
    body, reads = [], {}                             # variable -> the argument it holds
    for line in lines:
        if not (m := _STATEMENT.match(line)):
            body.append(line)
            continue
        lhs, rhs = m.group(1), _VARIABLE.sub(lambda v: reads.get(v.group(0), v.group(0)),
                                             m.group(2))
        reads.pop(lhs, None)
        if lhs[0] == "a" and _READ.match(rhs):
            reads[lhs] = rhs
        else:
            body.append(f"  {lhs}={rhs};")
    used = set(_VARIABLE.findall("\n".join(x for x in body if not _DECLARATION.match(x))))
    out = []
    for line in body:
        if m := _DECLARATION.match(line):
            keep = [v for v in m.group(1).split(", ") if v in used]
            if not keep:
                continue
            line = f"  casadi_real {', '.join(keep)};"
        out.append(line)
    return out


READ_BACK = 20          # statements between a value's assignment and a use that reads it back
_LITERAL = re.compile(r"^-?[0-9.]+(e[+-]?[0-9]+)?$")


def read_back(c: str, after: int) -> str:
    """In the stages, a use of aN more than `after` statements past aN's assignment reads the
    result aN was stored to, if it was and aN is not a literal (module docstring)."""
    return _rewrite_stages(c, lambda body: _read_back(body, after))


def _read_back(lines: list[str], after: int) -> list[str]:
    out, assigned, stored = [], {}, {}     # variable -> its line; -> (its result, that line)

    def use(v: re.Match) -> str:
        x = stored.get(v.group(0))
        return x[0] if x is not None and i - x[1] > after else v.group(0)

    for i, line in enumerate(lines):
        if not (m := _STATEMENT.match(line)):
            out.append(line)
            continue
        lhs, rhs = m.group(1), m.group(2)
        if lhs[0] == "a":
            rhs = _VARIABLE.sub(use, rhs)
            stored.pop(lhs, None)
            assigned[lhs] = None if _LITERAL.match(rhs) else i
        elif assigned.get(rhs) is not None and rhs not in stored:
            stored[rhs] = (lhs, assigned[rhs])
        else:
            rhs = _VARIABLE.sub(use, rhs)
        out.append(f"  {lhs}={rhs};")
    return out


def bottom_up(c: str, names: frozenset) -> str:
    """The stages of the Functions named rescheduled bottom up (module docstring)."""
    return _rewrite_stages(c, _bottom_up, names)


def stage_bodies(c: str) -> dict[str, list[str]]:
    """{the Function's name: its stage's body, as the passes read it} (harness.studies.pressure)."""
    bodies, lines = [], c.split("\n")
    _rewrite_stages(c, lambda body: bodies.append(body) or body)
    names = [_COMMENT.match(lines[k - 1]).group(1)
             for k, ln in enumerate(lines) if _STAGE.match(ln)]
    return dict(zip(names, bodies))


def stage_graph(lines: list[str]) -> tuple[list, list, list, dict, list]:
    """A stage's body as a graph, one node a statement: (nodes, deps, users, stores, reads). A
    node is (its result, or None for a value; its rhs as text and the nodes it reads); deps[i]
    and users[i] the nodes node i reads and that read it; stores[i] the results that copy value
    i; reads[i] the values whose results node i reads back (`read_back`: the value is in the
    rhs as its result's name, so a new order must keep the read after that result's store).
    CasADi reuses variables, so a read is of the latest assignment before it; literals are read
    in place, copies alias."""
    nodes, current, stores = [], {}, {}   # variable -> a node or a literal
    slot, reads = {}, []                  # result -> the value node stored there
    for line in lines:
        if not (m := _STATEMENT.match(line)):
            continue
        lhs, rhs = m.groups()
        if lhs[0] == "a" and _LITERAL.match(rhs):
            current[lhs] = f"({rhs})" if rhs[0] == "-" else rhs
        elif lhs[0] == "a" and _VARIABLE.fullmatch(rhs):
            current[lhs] = current[rhs]
        elif _VARIABLE.fullmatch(rhs) and isinstance(current[rhs], int):
            stores.setdefault(current[rhs], []).append(lhs)
            slot[lhs] = current[rhs]
        else:
            back = _RESULT.findall(rhs)
            if any(r not in slot for r in back):
                raise AssertionError(f"a stage reads a result before it is written: {line!r}")
            reads.append(sorted({slot[r] for r in back}))
            nodes.append((None if lhs[0] == "a" else lhs,
                          [current[x] if k % 2 else x for k, x in enumerate(_VARIABLE.split(rhs))]))
            if lhs[0] == "a":
                current[lhs] = len(nodes) - 1
            else:
                slot[lhs] = len(nodes) - 1
    deps = [sorted({x for x in rhs if isinstance(x, int)}) for _, rhs in nodes]
    users = [[] for _ in nodes]
    for i, d in enumerate(deps):
        for j in d:
            users[j].append(i)
    return nodes, deps, users, stores, reads


def _bottom_up(lines: list[str]) -> list[str]:
    # a value's stores stay right behind it
    nodes, deps, users, stores, reads = stage_graph(lines)
    order = _schedule(deps, users, reads)
    pos = {i: k for k, i in enumerate(order)}
    last = [max((pos[u] for u in us), default=-1) for us in users]
    # emitted in that order, each value in the lowest variable free at its assignment
    name, free, body, fresh = {}, [], [], 0
    for k, i in enumerate(order):
        result, rhs = nodes[i]
        text = "".join(f"a{name[x]}" if isinstance(x, int) else x for x in rhs)
        for j in deps[i]:
            if last[j] == k:
                heapq.heappush(free, name[j])
        if result is None:
            if free:
                name[i] = heapq.heappop(free)
            else:
                name[i], fresh = fresh, fresh + 1
            result = f"a{name[i]}"
        body.append(f"  {result}={text};")
        body += [f"  {r}={result};" for r in stores.get(i, ())]
        if result[0] == "a" and last[i] < 0:
            heapq.heappush(free, name[i])         # stored only
    names = [f"a{v}" for v in range(fresh)]
    return ([f"  casadi_real {', '.join(names[k:k + 12])};" for k in range(0, fresh, 12)]
            + body + ["  return 0;"])


def _written_before_read(lines: list[str]) -> list[str]:
    """lines, unchanged, once every result a stage reads back is written before (else
    AssertionError: the stage would read the previous call's value)."""
    stage_graph(lines)
    return lines


def _schedule(deps: list[list[int]], users: list[list[int]], reads: list[list[int]]) -> list[int]:
    """The nodes in the order bottom-up list scheduling gives: from the results back, a node
    once all its users, and all that read its result back, are placed; of those, first the one
    that makes the fewest values live (its operands not yet live, less itself), then the one
    that went live last (depth first), then the later in CasADi's order. A read back is an
    order only: it keeps no value live."""
    n = len(deps)
    waiting = [len(us) for us in users]         # users (and readers back) not yet placed
    for r in reads:
        for j in r:
            waiting[j] += 1
    opens = [len(d) for d in deps]              # operands not yet live
    went_live = [-1] * n

    def key(i: int) -> tuple:
        return (opens[i] - (1 if users[i] else 0), -went_live[i], -i)

    heap = [key(i) for i in range(n) if waiting[i] == 0]
    heapq.heapify(heap)
    placed, rev = [False] * n, []
    while heap:
        k = heapq.heappop(heap)
        i = -k[2]
        if placed[i] or k != key(i):            # placed, or an entry its key has left behind
            continue
        placed[i] = True
        rev.append(i)
        for j in deps[i]:
            if went_live[j] < 0:
                went_live[j] = len(rev)
                for u in users[j]:
                    if not placed[u]:
                        opens[u] -= 1
                        if waiting[u] == 0:
                            heapq.heappush(heap, key(u))
            waiting[j] -= 1
            if waiting[j] == 0:
                heapq.heappush(heap, key(j))
        for j in reads[i]:
            waiting[j] -= 1
            if waiting[j] == 0:
                heapq.heappush(heap, key(j))
    if len(rev) != n:
        raise AssertionError("a stage of CasADi's C is not a graph this pass can order")
    return rev[::-1]


_CONFIG_C = re.compile(r"^/\* Configuration this file was compiled with \*/\n"
                       r"CASADI_SYMBOL_EXPORT void \w+_casadi_version\(.*?\n}\n"
                       r"CASADI_SYMBOL_EXPORT int \w+_casadi_int_size.*?\n"
                       r"CASADI_SYMBOL_EXPORT int \w+_casadi_real_size.*?\n", re.M | re.S)
_CONFIG_H = re.compile(r"^(void \w+_casadi_version\(|int \w+_casadi_(int|real)_size\().*\n",
                       re.M)


def export(name: str, functions: list[ca.Function], roles: bool = False,
           real: str = "double", reductions: frozenset = frozenset()) -> tuple[str, str]:
    """(C text, header text) of the Functions, post-processed: NAME_casadi.c/.h, or with roles
    NAME_roles.c/.h (module docstring; always double: only verify uses them). real = "float"
    (build.real): casadi_real is float, and every literal and math call a float one
    (cformat.single_precision). The stages of the Functions named in `reductions` (many
    arguments, few results) are scheduled bottom up."""
    stem = f"{name}_roles" if roles else f"{name}_casadi"
    cg = ca.CodeGenerator(stem, options(stem if roles else name, real))
    for f in functions:
        cg.add(f)
    with tempfile.TemporaryDirectory() as tmp:
        cg.generate(tmp + "/")
        c = Path(tmp, f"{stem}.c").read_text()
        h = Path(tmp, f"{stem}.h").read_text()
    c = _NON_STATIC_HELPER.sub(r"static \1 \2(", c)
    c = _REAL_CONDITION.sub(r"(\1!=0?", c)
    c = _REAL_NOT.sub(r"(\1==0)", c)
    c = _REAL_LOGIC.sub(r"(\1!=0\2\3!=0)", c)
    if roles:
        c, h = _CONFIG_C.sub("", c, count=1), _CONFIG_H.sub("", h)
        if f"{stem}_casadi_version" in c or f"{stem}_casadi_version" in h:
            raise AssertionError("CasADi's configuration functions were not removed")
    old_fn = re.compile(rf"\b{name}_{_VERSION_FN}\(")
    c, h = (old_fn.sub(f"{name}_{VERSION_FN}(", x) for x in (c, h))
    c = c.replace("#include <math.h>\n", f'#include <math.h>\n#include "{stem}.h"\n\n' + _PRAGMA, 1)
    if not roles:
        c = read_back(inline_inputs(early_stores(dense_io(c))), READ_BACK)
        c = _rewrite_stages(bottom_up(c, reductions), _written_before_read)
        h = _DENSE_NOTE + h
    if real == "float":
        c = single_precision(c)
    return _tidy(c), _tidy(h)


_WORK = re.compile(r"int (\w+)_work\(casadi_int \*sz_arg.*?\{\n"
                   r"  if \(sz_arg\) \*sz_arg = (\d+);\n  if \(sz_res\) \*sz_res = (\d+);\n"
                   r"  if \(sz_iw\) \*sz_iw = (\d+);\n  if \(sz_w\) \*sz_w = (\d+);", re.S)
WORK_KINDS = ("arg", "res", "iw", "w")


def work_sizes(c: str, symbol: str) -> dict[str, int]:
    """{arg, res, iw, w} that `symbol`_work of the exported C text reports."""
    for m in _WORK.finditer(c):
        if m.group(1) == symbol:
            return dict(zip(WORK_KINDS, map(int, m.groups()[1:])))
    raise AssertionError(f"no {symbol}_work in CasADi's C")


def _tidy(text: str) -> str:
    """No trailing blanks, one final newline (CasADi's header ends without one)."""
    return "\n".join(line.rstrip() for line in text.splitlines()) + "\n"
