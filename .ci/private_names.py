"""Private names (a leading underscore) used outside the module that defines them: `python .ci/private_names.py [src/wbik]`."""
import ast, pathlib, collections, sys
root = pathlib.Path(sys.argv[1] if len(sys.argv)>1 else "src/wbik")
# The compiled extension is private by convention (its stubs are _core.pyi): wbik/native.py,
# its one entry, is where it may be imported.
EXEMPT = {("_core", "native.py")}
defs = {}
uses = collections.Counter(); where = collections.defaultdict(set)
for f in root.rglob("*.py"):
    tree = ast.parse(f.read_text())
    local = set()
    for node in ast.walk(tree):
        if isinstance(node,(ast.FunctionDef,ast.ClassDef,ast.AsyncFunctionDef)): local.add(node.name)
        if isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Store): local.add(node.attr)
        if isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store): local.add(node.id)
        if isinstance(node, ast.arg): local.add(node.arg)
    defs[f] = local
for f in root.rglob("*.py"):
    tree = ast.parse(f.read_text())
    for node in ast.walk(tree):
        name = None
        if isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Load):
            name = node.attr
        elif isinstance(node, ast.ImportFrom):
            for a in node.names:
                if a.name.startswith("_") and not a.name.startswith("__") and (a.name, f.name) not in EXEMPT:
                    uses[a.name]+=1; where[a.name].add(f"{f}: from {node.module} import")
            continue
        if name and name.startswith("_") and not name.startswith("__") and name not in defs[f]:
            uses[name]+=1; where[name].add(str(f))
print(len(uses), "private names used outside the module that defines them")
for k,v in sorted(uses.items()): print(f"  {k}: {sorted(where[k])}")
