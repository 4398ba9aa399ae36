"""Writes sequential_records.json: run it with PYTHONPATH pointing at the code whose
sequential (K = 1) records the look-ahead must keep reproducing. First run on main before
the look-ahead landed; run again once on the fixed-order arithmetic of issue 23 (the
records' last bits had depended on the CPU's BLAS kernel)."""
import hashlib, json
from sembas_client import ExplorerConfig, run
from sembas_client.shapes import Sphere
from analysis.campaigns.explore import ExplorationSpec, in_process_classifier

def digest(record):
    h = hashlib.sha256()
    for s in record.samples:
        h.update(json.dumps([s.id, [float(c).hex() for c in s.point], bool(s.cls), s.stage.value, bool(s.used)]).encode())
    return h.hexdigest()

out = {}
sph = Sphere(3, 0.25)
r = run(sph.classify, ExplorerConfig())
out["sphere3"] = {"samples": r.sample_count, "digest": digest(r), "volume": r.volume}
spec = ExplorationSpec("inside_edge", "scalar", "pass", config=ExplorerConfig(boundary_points=40), features=False)
r = run(in_process_classifier(spec), spec.config, domain=spec.domain)
out["scalar_inside_edge_pass_40"] = {"samples": r.sample_count, "digest": digest(r), "volume": r.volume}
print(json.dumps(out, indent=1))
