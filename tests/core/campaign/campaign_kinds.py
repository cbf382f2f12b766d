"""A tiny run kind for the orchestration tests (imported by name in worker processes)."""
from pathlib import Path


def write_value(spec, out_path: Path, workdir: Path) -> dict:
    if spec.params.get("fail"):
        raise RuntimeError("planned failure")
    text = str(spec.params.get("value"))
    if "needs" in spec.params:  # a phase-1 run reads its phase-0 input
        text += " after " + (Path(workdir) / "runs" / f"{spec.params['needs']}.h5").read_text()
    Path(out_path).write_text(text)
    return {"value": spec.params.get("value")}
