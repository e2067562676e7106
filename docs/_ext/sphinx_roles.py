"""A griffe extension for the API reference, for three Sphinx habits of the package's sources
(and one detail of the page):

- roles in docstrings (:class:`~osteodrill.Server`, :func:`evaluate`, :mod:`.errors`), which
  Markdown would print as they are: each becomes inline code, linked (an optional autorefs
  cross-reference) when the name resolves to an object of the package, plain code when it
  does not: never a warning;
- a paragraph ending in ``::`` before an indented block (reST's literal block): one colon,
  the block is Markdown's indented code already;
- ``#:`` comments above a constant (``#: Task versions this client registers ...``), which
  are its documentation: they become its docstring;
- an instance attribute set in ``__init__`` (``self.spec_proto = self._backend.session.spec``)
  is shown by its name and annotation, without the private expression it was assigned.

Used by mkdocs.yml (plugins → mkdocstrings → python → options → extensions); not a page.
"""

from __future__ import annotations

import html
import re

import griffe

LITERAL = re.compile(r"(?<=\S)::(?=\n[ \t]*\n[ \t]+\S)")
ROLE = re.compile(r":(?:py:)?(?:class|func|meth|mod|attr|data|exc|obj|const):`(~?)([^`<>]+?)`")

#: Where the flat modules went in the layered package (their old paths still import).
MOVED = {
    "client": "core.client",
    "server": "core.server",
    "errors": "core.errors",
    "progress": "core.progress",
    "pipeline": "envs.pipeline",
    "render": "envs.render",
    "sb3": "envs.sb3",
    "evaluation": "eval.evaluation",
    "detectors": "eval.detectors",
    "baselines": "eval.baselines",
    "datasets": "eval.datasets",
    "validation": "eval.validation",
    "training": "train.sb3",
    "supervised": "train.supervised",
    "rllib": "train.rllib",
}


class SphinxRoles(griffe.Extension):
    def on_package(self, *, pkg: griffe.Module, loader: griffe.GriffeLoader, **kwargs) -> None:
        self._collection = loader.modules_collection
        self._walk(pkg)

    def _walk(self, obj: griffe.Object) -> None:
        if obj.is_attribute and obj.docstring is None:
            self._comment_docstring(obj)
        if obj.is_attribute and "instance-attribute" in obj.labels and "class-attribute" not in obj.labels:
            obj.value = None
        if obj.docstring is not None and "::" in obj.docstring.value:
            obj.docstring.value = LITERAL.sub(":", obj.docstring.value)
        if obj.docstring is not None and ":`" in obj.docstring.value:
            obj.docstring.value = ROLE.sub(lambda m: self._ref(obj, m[1] == "~", m[2].strip()), obj.docstring.value)
        for member in obj.members.values():
            if not member.is_alias:
                self._walk(member)

    @staticmethod
    def _comment_docstring(obj: griffe.Object) -> None:
        try:
            lines = obj.lines_collection[obj.filepath]
        except Exception:
            return
        if not obj.lineno or obj.lineno > len(lines):
            return
        first = obj.lineno - 1
        while first > 0 and lines[first - 1].lstrip().startswith("#:"):
            first -= 1
        comment = [line.lstrip()[2:].removeprefix(" ") for line in lines[first : obj.lineno - 1]]
        if comment:
            obj.docstring = griffe.Docstring("\n".join(comment), lineno=first + 1, endlineno=obj.lineno - 1, parent=obj)

    def _find(self, path: str):
        try:
            found = self._collection[path]
            return found.final_target.path if found.is_alias else found.path
        except Exception:  # not there, or an alias that does not resolve statically
            return None

    def _candidates(self, obj: griffe.Object, target: str):
        if target.startswith("."):
            module = obj if obj.is_module else obj.module
            base = module if module.is_package else module.parent
            rest = target.lstrip(".")
            for _ in range(len(target) - len(rest) - 1):
                base = base.parent or base
            yield f"{base.path}.{rest}"
            return
        scope = obj
        while scope is not None:  # the object, its class, its module, the packages above
            yield f"{scope.path}.{target}"
            scope = scope.parent
        yield target
        head, _, tail = target.partition(".")
        if head == "osteodrill" and tail:
            old, _, name = tail.partition(".")
            if old in MOVED:
                yield f"osteodrill.{MOVED[old]}" + (f".{name}" if name else "")

    def _ref(self, obj: griffe.Object, short: bool, target: str) -> str:
        found = next(filter(None, map(self._find, self._candidates(obj, target))), None)
        if short:
            shown = target.rsplit(".", 1)[-1]
        elif target.startswith("."):  # relative (:mod:`.errors`): the full path reads better
            shown = found or target.lstrip(".")
        else:
            shown = target
        code = f"<code>{html.escape(shown)}</code>"
        if found is None:
            return code
        return f'<autoref identifier="{html.escape(found)}" optional>{code}</autoref>'
