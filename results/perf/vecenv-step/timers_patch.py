"""Adds per-part timers to python/src/lib.rs (before: ba9868c, after: py-speed) for parts.py:
python timers_patch.py SRC.rs DST.rs before|after. Not part of the package."""
import sys
src, dst, which = sys.argv[1], sys.argv[2], sys.argv[3]
s = open(src).read()
prof = '''
static PROF: [std::sync::atomic::AtomicU64; 12] = [const { std::sync::atomic::AtomicU64::new(0) }; 12];
static PROF_N: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
const PROF_NAMES: [&str; 12] = ["read_options", "write_actor x2", "to_physical", "pending inputs", "backend.step", "features", "pending outputs+restart", "done pass (+hold)", "redraw+hold+list", "copies (take+fill+wrap)", "-", "-"];
fn prof(k: usize, t: std::time::Instant) -> std::time::Instant { PROF[k].fetch_add(t.elapsed().as_nanos() as u64, std::sync::atomic::Ordering::Relaxed); std::time::Instant::now() }
#[pyfunction]
fn prof_report() -> Vec<(String, f64)> { let n = PROF_N.swap(0, std::sync::atomic::Ordering::Relaxed).max(1) as f64; PROF_NAMES.iter().enumerate().map(|(k, name)| (name.to_string(), PROF[k].swap(0, std::sync::atomic::Ordering::Relaxed) as f64 / n / 1000.0)).collect() }
'''
s = s.replace("fn value_err(msg: impl std::fmt::Display) -> PyErr {", prof + "\nfn value_err(msg: impl std::fmt::Display) -> PyErr {", 1)
s = s.replace("    m.add_class::<Batch>()?;", "    m.add_class::<Batch>()?;\n    m.add_function(wrap_pyfunction!(prof_report, m)?)?;", 1)
def rep(a, b):
    global s
    assert s.count(a) >= 1, a
    s = s.replace(a, b, 1)
if which == "before":
    rep("        self.read_options(options)?;\n", "        PROF_N.fetch_add(1, std::sync::atomic::Ordering::Relaxed);\n        let t = std::time::Instant::now();\n        self.read_options(options)?;\n        let t = prof(0, t);\n")
    rep("        write_actor(auav, \"auav\", acts, 3, 2)?;\n", "        write_actor(auav, \"auav\", acts, 3, 2)?;\n        let t = prof(1, t);\n")
    rep("        // NEXT_STEP: an env whose episode ended last step ignores its action.", "        let t = prof(2, t);\n        // NEXT_STEP: an env whose episode ended last step ignores its action.")
    rep("        let (backend, input, out) = (&mut self.backend, &self.input, &mut self.out);\n", "        let t = prof(3, t);\n        let (backend, input, out) = (&mut self.backend, &self.input, &mut self.out);\n")
    rep("            .map_err(|e| PyRuntimeError::new_err(format!(\"{e:#}\")))?;\n        if self.features", "            .map_err(|e| PyRuntimeError::new_err(format!(\"{e:#}\")))?;\n        let t = prof(4, t);\n        if self.features")
    rep("        let out = &mut self.out;\n        // The envs that did not land", "        let t = prof(5, t);\n        let out = &mut self.out;\n        // The envs that did not land")
    rep("        self.redraw_finished()?;\n", "        let t = prof(6, t);\n        self.redraw_finished()?;\n        let t = prof(8, t);\n")
    rep("                self.pending_list.push(i);\n            }\n        }\n        Ok(())", "                self.pending_list.push(i);\n            }\n        }\n        prof(7, t);\n        Ok(())")
else:
    rep("        self.read_options(options)?;\n", "        PROF_N.fetch_add(1, std::sync::atomic::Ordering::Relaxed);\n        let t = std::time::Instant::now();\n        self.read_options(options)?;\n        let t = prof(0, t);\n")
    rep("        write_actors(muav, auav, acts)?;\n", "        write_actors(muav, auav, acts)?;\n        let t = prof(1, t);\n")
    rep("        // NEXT_STEP: an env whose episode ended last step ignores its action.", "        let t = prof(2, t);\n        // NEXT_STEP: an env whose episode ended last step ignores its action.")
    rep("        let (backend, input, out) = (&mut self.backend, &self.input, &mut self.out);\n", "        let t = prof(3, t);\n        let (backend, input, out) = (&mut self.backend, &self.input, &mut self.out);\n")
    rep("            .map_err(|e| PyRuntimeError::new_err(format!(\"{e:#}\")))?;\n        if self.features", "            .map_err(|e| PyRuntimeError::new_err(format!(\"{e:#}\")))?;\n        let t = prof(4, t);\n        if self.features")
    rep("        let out = &mut self.out;\n        // The envs that did not land", "        let t = prof(5, t);\n        let out = &mut self.out;\n        // The envs that did not land")
    rep("        // `terminated` from `done` and the envs", "        let t = prof(6, t);\n        // `terminated` from `done` and the envs")
    rep("        self.redraw_finished()?;\n", "        let t = prof(7, t);\n        self.redraw_finished()?;\n")
    rep("            self.pending_list.extend_from_slice(&self.done_list);\n        }\n        Ok(())", "            self.pending_list.extend_from_slice(&self.done_list);\n        }\n        prof(8, t);\n        Ok(())")
    rep("        let b = &mut *b;\n        let kinds = b.copy_kinds();", "        let t = std::time::Instant::now();\n        let b = &mut *b;\n        let kinds = b.copy_kinds();")
    rep("        Ok(Some(PyTuple::new(py, items)?))", "        let r = PyTuple::new(py, items)?;\n        prof(9, t);\n        Ok(Some(r))")
open(dst, "w").write(s)
