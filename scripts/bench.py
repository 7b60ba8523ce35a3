"""Run the benchmarks in bench/ (all, or the one named), print their JSON records and
write them to out/bench/<name>.jsonl (SPEC 8)."""
import glob
import json
import os
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def run(name: str) -> int:
    script = os.path.join(ROOT, "bench", f"{name}.py")
    if not os.path.isfile(script):
        print(f"bench: no benchmark named {name!r} in bench/", file=sys.stderr)
        return 2
    out_path = os.path.join(ROOT, "out", "bench", f"{name}.jsonl")
    os.makedirs(os.path.dirname(out_path), exist_ok=True)
    proc = subprocess.Popen([sys.executable, script], stdout=subprocess.PIPE, text=True, cwd=ROOT)
    records = []
    for line in proc.stdout:
        line = line.strip()
        if line.startswith("{"):
            try:
                records.append(json.loads(line))
            except json.JSONDecodeError:
                continue
            print(line, flush=True)
    rc = proc.wait()
    tmp = out_path + ".part"
    with open(tmp, "w") as f:
        for r in records:
            f.write(json.dumps(r) + "\n")
    os.replace(tmp, out_path)
    print(f"bench: {name}: {len(records)} records -> {os.path.relpath(out_path, ROOT)}", file=sys.stderr)
    return rc


def main(argv):
    names = argv or sorted(os.path.splitext(os.path.basename(p))[0]
                           for p in glob.glob(os.path.join(ROOT, "bench", "*.py"))
                           if not os.path.basename(p).startswith("_"))
    return max([run(n) for n in names] or [0])


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
