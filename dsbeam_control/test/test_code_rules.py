"""Rules a linter does not see: private names stay in their module; no import cycles.

The model library's modules import each other without a cycle, anywhere in a module.
"""

import ast
import pathlib
import re

import pytest

REPO = pathlib.Path(__file__).resolve().parents[2]
SOURCES = [p for root in ('dsbeam_control', 'dsbeam_sim_node', 'tests')
           for p in sorted((REPO / root).rglob('*.py')) if 'build' not in p.parts]
KINEMATICS = REPO / 'dsbeam_control' / 'dsbeam_control' / 'kinematics'


def _defined_private_names(source):
    """Underscore names a module defines: functions, classes, assignments, fields, attributes."""
    return (set(re.findall(r'(?:def|class)\s+(_\w+)', source))
            | set(re.findall(r'^\s*(_\w+)\s*[:=]', source, re.M))
            | set(re.findall(r'\bself\.(_\w+)\s*[:=]', source))
            | set(re.findall(r'\bobject\.__setattr__\(self, \'(_\w+)\'', source)))


def _foreign_private_uses(path):
    source = path.read_text()
    defined = _defined_private_names(source)
    out = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.ImportFrom):
            out += [(node.lineno, 'import %s from %s' % (a.name, node.module)) for a in node.names
                    if a.name.startswith('_') and not a.name.startswith('__')]
        elif (isinstance(node, ast.Attribute) and node.attr.startswith('_')
              and not node.attr.startswith('__') and node.attr not in defined):
            owner = node.value
            if isinstance(owner, ast.Name) and owner.id in ('self', 'cls', 'os'):
                continue      # os._exit: the documented way to leave a forked child
            if isinstance(owner, ast.Call) and getattr(owner.func, 'id', '') == 'super':
                continue
            out.append((node.lineno, '%s.%s' % (ast.unparse(owner), node.attr)))
    return ['%s:%d %s' % (path.name, line, use) for line, use in out]


def test_the_rule_sees_the_cases_it_is_for(tmp_path):
    probe = tmp_path / 'probe.py'
    probe.write_text('from x.racks import _exact\nimport y\n\n\ndef f(model):\n'
                     '    return model._pose(1), y._kernel, self._own\n')
    found = _foreign_private_uses(pathlib.Path(probe))
    assert len(found) == 3 and not any('_own' in f for f in found)


@pytest.mark.parametrize('path', SOURCES, ids=lambda p: str(p.relative_to(REPO)))
def test_no_module_uses_another_modules_private_names(path):
    # What is shared is public and documented; ruff's PLC2701 sees only absolute imports.
    assert _foreign_private_uses(path) == []


def _relative_imports(path):
    """Sibling modules a kinematics module imports anywhere (module level or in a function)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.level == 1:
            if node.module:
                out.add(node.module.split('.')[0])
            else:
                out.update(a.name for a in node.names)
    return out - {path.stem}


def test_the_model_library_has_no_import_cycle():
    graph = {p.stem: _relative_imports(p) for p in KINEMATICS.glob('*.py')
             if p.stem != '__init__'}
    done, path = set(), []

    def visit(module):
        if module in path:
            raise AssertionError('import cycle: ' + ' -> '.join(path[path.index(module):]
                                                                 + [module]))
        if module in done or module not in graph:
            return
        path.append(module)
        for dependency in sorted(graph[module]):
            visit(dependency)
        path.pop()
        done.add(module)
    for module in sorted(graph):
        visit(module)
