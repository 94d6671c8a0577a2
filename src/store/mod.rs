//! The daemon's store (sled): components (base mesh, template, transfer
//! map, frame), the maps of its variants (meshes of other connectivity),
//! runs, the latents of every ingested timestep, analysis results and
//! alerts. Survives restarts and `kill -9`: a timestep counts
//! as ingested only once its record is in the store and flushed, and the
//! watcher asks the store before it reports a file, so every timestep is
//! encoded once, also across crashes.
//!
//! Every value starts with a schema version (a byte for the binary step
//! records, a `"v"` field for JSON records), so a record written by another
//! version of cosma is detected, not misread.

mod records;

pub use records::{
    Alert, AlertStatus, AnalysisRecord, BranchesRecord, CandidateRecord, ComparisonRecord, ComponentRecord, Failure,
    FileStamp, LiveRecord, RecordError, RunRecord, ScoresRecord, StepRecord, VariantRecord,
};
use serde::{de::DeserializeOwned, Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Schema version of every record this build writes.
pub const SCHEMA: u32 = 1;

/// Why the store failed.
#[derive(Debug, thiserror::Error)]
#[allow(missing_docs)] // variant fields are named in the messages
pub enum StoreError {
    /// sled failed (I/O, corruption, the file lock held by another process).
    #[error("store {}: {source}", path.display())]
    Sled { path: PathBuf, source: sled::Error },
    /// Another process (another daemon, a `cosma` command) holds the
    /// store's file lock, still after [`Store::open`]'s wait.
    #[error(
        "store {} is in use by another cosma process (the lock is held); stop it or use another store.path",
        path.display()
    )]
    Locked { path: PathBuf },
    /// A record has another schema version than this build understands.
    #[error("store record {tree}/{key}: schema version {found}, this cosma reads {expected}")]
    Version { tree: &'static str, key: String, found: u32, expected: u32 },
    /// A record's bytes do not decode.
    #[error("store record {tree}/{key}: {msg}")]
    Corrupt { tree: &'static str, key: String, msg: String },
}

/// The store: one sled database with a tree per kind of record.
pub struct Store {
    path: PathBuf,
    db: sled::Db,
    components: sled::Tree,
    runs: sled::Tree,
    steps: sled::Tree,
    analysis: sled::Tree,
    alerts: sled::Tree,
    failures: sled::Tree,
    variants: sled::Tree,
    live: sled::Tree,
}

/// `{"v": SCHEMA, "record": ...}`: the JSON records' envelope.
#[derive(Serialize, Deserialize)]
struct Envelope<T> {
    v: u32,
    record: T,
}

fn key2(a: &str, b: &str) -> Vec<u8> {
    let mut k = Vec::with_capacity(a.len() + b.len() + 1);
    k.extend_from_slice(a.as_bytes());
    k.push(0);
    k.extend_from_slice(b.as_bytes());
    k
}

/// `component \0 run \0 step (big-endian)`: steps of a run sort by number.
fn step_key(component: &str, run: &str, step: u64) -> Vec<u8> {
    let mut k = key2(component, run);
    k.push(0);
    k.extend_from_slice(&step.to_be_bytes());
    k
}

/// Seconds since the Unix epoch, now: the time stamp of every record
/// (0 on a clock before 1970).
pub fn now_secs() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs())
}

/// How long [`Store::open`] waits for the file lock of a store that was
/// just closed.
const LOCK_WAIT: std::time::Duration = std::time::Duration::from_secs(1);

/// `sled::open`, retried while the store's file lock is held, for at most
/// `wait`. sled 0.34 releases the lock from its flusher thread after the
/// last handle is dropped (spacejam/sled#1289), so reopening a store the
/// same process just closed (a restart of the service, a test) can find
/// it still locked for a few milliseconds. Another process holding the
/// store keeps it locked and the error comes back after `wait`.
fn open_waiting_for_lock(path: &Path, wait: std::time::Duration) -> Result<sled::Db, sled::Error> {
    let start = std::time::Instant::now();
    loop {
        match sled::open(path) {
            // sled words it "could not acquire lock on …" (an io::Error of
            // kind Other wrapping the WouldBlock of flock).
            Err(sled::Error::Io(e)) if is_lock_error(&e) && start.elapsed() < wait => {
                std::thread::sleep(std::time::Duration::from_millis(10));
            }
            other => return other,
        }
    }
}

/// Whether sled's error is its file lock being held by someone else.
fn is_lock_error(e: &std::io::Error) -> bool {
    e.to_string().contains("could not acquire lock")
}

/// The step number at the end of a [`step_key`].
fn step_of_key(k: &[u8]) -> Result<u64, StoreError> {
    let tail = k.len().checked_sub(8).and_then(|at| <[u8; 8]>::try_from(&k[at..]).ok());
    let tail = tail.ok_or_else(|| StoreError::Corrupt { tree: "steps", key: show(k), msg: "key too short".into() })?;
    Ok(u64::from_be_bytes(tail))
}

fn show(key: &[u8]) -> String {
    String::from_utf8_lossy(key).replace('\0', "/")
}

impl Store {
    /// Opens (or creates) the store at `path`.
    pub fn open(path: impl AsRef<Path>) -> Result<Self, StoreError> {
        let path = path.as_ref().to_path_buf();
        let err = |source| StoreError::Sled { path: path.clone(), source };
        let db = open_waiting_for_lock(&path, LOCK_WAIT).map_err(|source| match source {
            sled::Error::Io(e) if is_lock_error(&e) => StoreError::Locked { path: path.clone() },
            source => err(source),
        })?;
        let tree = |name: &str| db.open_tree(name).map_err(err);
        Ok(Store {
            components: tree("components")?,
            runs: tree("runs")?,
            steps: tree("steps")?,
            analysis: tree("analysis")?,
            alerts: tree("alerts")?,
            failures: tree("failures")?,
            variants: tree("variants")?,
            live: tree("live")?,
            db,
            path,
        })
    }

    fn sled<T>(&self, r: Result<T, sled::Error>) -> Result<T, StoreError> {
        r.map_err(|source| StoreError::Sled { path: self.path.clone(), source })
    }

    fn put_json<T: Serialize>(&self, tree: &sled::Tree, key: &[u8], record: &T) -> Result<(), StoreError> {
        self.sled(tree.insert(key, json_bytes(record)))?;
        Ok(())
    }

    fn get_json<T: DeserializeOwned>(
        &self,
        name: &'static str,
        tree: &sled::Tree,
        key: &[u8],
    ) -> Result<Option<T>, StoreError> {
        match self.sled(tree.get(key))? {
            None => Ok(None),
            Some(bytes) => decode_json(name, key, &bytes).map(Some),
        }
    }

    /// Stores a component (replacing an older record of the same name).
    pub fn put_component(&self, rec: &ComponentRecord) -> Result<(), StoreError> {
        self.put_json(&self.components, rec.name.as_bytes(), rec)
    }

    /// The stored component of that name.
    pub fn component(&self, name: &str) -> Result<Option<ComponentRecord>, StoreError> {
        self.get_json("components", &self.components, name.as_bytes())
    }

    /// Names of all stored components, sorted.
    pub fn component_names(&self) -> Result<Vec<String>, StoreError> {
        self.components.iter().keys().map(|k| self.sled(k).map(|k| String::from_utf8_lossy(&k).into_owned())).collect()
    }

    /// Stores what is known about a run.
    pub fn put_run(&self, component: &str, rec: &RunRecord) -> Result<(), StoreError> {
        self.put_json(&self.runs, &key2(component, &rec.name), rec)
    }

    /// One run's record.
    pub fn run(&self, component: &str, run: &str) -> Result<Option<RunRecord>, StoreError> {
        self.get_json("runs", &self.runs, &key2(component, run))
    }

    /// All runs of a component, by name.
    pub fn runs(&self, component: &str) -> Result<Vec<RunRecord>, StoreError> {
        self.component_json("runs", &self.runs, component)
    }

    /// Every JSON record of `tree` keyed `component \0 ...`, in key order.
    fn component_json<T: DeserializeOwned>(
        &self,
        name: &'static str,
        tree: &sled::Tree,
        component: &str,
    ) -> Result<Vec<T>, StoreError> {
        let mut prefix = component.as_bytes().to_vec();
        prefix.push(0);
        self.all_json(name, tree.scan_prefix(&prefix))
    }

    /// Decodes every record an iterator over a tree yields.
    fn all_json<T: DeserializeOwned>(
        &self,
        name: &'static str,
        iter: impl Iterator<Item = Result<(sled::IVec, sled::IVec), sled::Error>>,
    ) -> Result<Vec<T>, StoreError> {
        iter.map(|kv| {
            let (k, v) = self.sled(kv)?;
            decode_json(name, &k, &v)
        })
        .collect()
    }

    /// Stores a timestep's latents if that step is not stored yet. Returns
    /// false (and changes nothing) when it already is: ingest is
    /// exactly-once even if a file is reported twice.
    pub fn put_step(&self, component: &str, run: &str, step: u64, rec: &StepRecord) -> Result<bool, StoreError> {
        let key = step_key(component, run, step);
        let res = self.sled(self.steps.compare_and_swap(&key, None::<&[u8]>, Some(encode_step(rec))))?;
        Ok(res.is_ok())
    }

    /// Whether that step is stored.
    pub fn has_step(&self, component: &str, run: &str, step: u64) -> Result<bool, StoreError> {
        self.sled(self.steps.contains_key(step_key(component, run, step)))
    }

    /// All stored steps of a run, ascending.
    pub fn steps(&self, component: &str, run: &str) -> Result<Vec<(u64, StepRecord)>, StoreError> {
        let mut prefix = key2(component, run);
        prefix.push(0);
        self.steps
            .scan_prefix(&prefix)
            .map(|kv| {
                let (k, v) = self.sled(kv)?;
                Ok((step_of_key(&k)?, decode_step(&k, &v)?))
            })
            .collect()
    }

    /// The highest stored step of one run (keys only, no record decoded).
    pub fn last_step(&self, component: &str, run: &str) -> Result<Option<u64>, StoreError> {
        let mut prefix = key2(component, run);
        prefix.push(0);
        let Some(k) = self.steps.scan_prefix(&prefix).keys().next_back() else { return Ok(None) };
        step_of_key(&self.sled(k)?).map(Some)
    }

    /// Number of stored steps of one run (keys only, no record decoded).
    pub fn count_steps(&self, component: &str, run: &str) -> Result<usize, StoreError> {
        let mut prefix = key2(component, run);
        prefix.push(0);
        let mut n = 0;
        for k in self.steps.scan_prefix(&prefix).keys() {
            self.sled(k)?;
            n += 1;
        }
        Ok(n)
    }

    /// Number of stored steps over all components and runs.
    pub fn num_steps(&self) -> usize {
        self.steps.len()
    }

    /// Stores a component's latest analysis (replacing the one before).
    pub fn put_analysis(&self, component: &str, analysis: &AnalysisRecord) -> Result<(), StoreError> {
        self.put_json(&self.analysis, component.as_bytes(), analysis)
    }

    /// A component's latest analysis.
    pub fn analysis(&self, component: &str) -> Result<Option<AnalysisRecord>, StoreError> {
        self.get_json("analysis", &self.analysis, component.as_bytes())
    }

    /// A new number, larger than every one handed out before (also across
    /// restarts).
    pub fn next_id(&self) -> Result<u64, StoreError> {
        self.sled(self.db.generate_id())
    }

    /// Stores an alert, assigning its id (ascending).
    pub fn push_alert(&self, alert: &Alert) -> Result<Alert, StoreError> {
        let id = self.sled(self.db.generate_id())?;
        let alert = Alert { id, ..alert.clone() };
        self.put_json(&self.alerts, &id.to_be_bytes(), &alert)?;
        Ok(alert)
    }

    /// All alerts, oldest first.
    pub fn alerts(&self) -> Result<Vec<Alert>, StoreError> {
        self.all_json("alerts", self.alerts.iter())
    }

    /// The alert about `run` of `component`, if one was raised (there is
    /// at most one per run: an early alert is settled, not repeated).
    pub fn alert_of(&self, component: &str, run: &str) -> Result<Option<Alert>, StoreError> {
        Ok(self.alerts()?.into_iter().find(|a| a.component == component && a.run == run))
    }

    /// Stores a changed alert under its id (an early alert settled).
    pub fn update_alert(&self, alert: &Alert) -> Result<(), StoreError> {
        self.put_json(&self.alerts, &alert.id.to_be_bytes(), alert)
    }

    /// Records where running `run` of `component` stands now.
    pub fn put_live(&self, component: &str, run: &str, rec: &LiveRecord) -> Result<(), StoreError> {
        self.put_json(&self.live, &key2(component, run), rec)
    }

    /// Where running `run` of `component` stood at its latest judged state.
    pub fn live(&self, component: &str, run: &str) -> Result<Option<LiveRecord>, StoreError> {
        self.get_json("live", &self.live, &key2(component, run))
    }

    /// One stored step of a run.
    pub fn step(&self, component: &str, run: &str, step: u64) -> Result<Option<StepRecord>, StoreError> {
        let key = step_key(component, run, step);
        match self.sled(self.steps.get(&key))? {
            None => Ok(None),
            Some(v) => decode_step(&key, &v).map(Some),
        }
    }

    /// Records that `path` failed with `error` at `time` (seconds since the
    /// epoch), as the file was then (`stamp`: None when the file is not
    /// to blame, so it is tried again); returns the updated record.
    pub fn record_failure(
        &self,
        path: &Path,
        error: &str,
        time: u64,
        stamp: Option<FileStamp>,
    ) -> Result<Failure, StoreError> {
        let key = path.to_string_lossy().into_owned();
        let f = match self.get_json::<Failure>("failures", &self.failures, key.as_bytes())? {
            Some(old) => Failure { error: error.to_string(), last: time, count: old.count + 1, stamp, ..old },
            None => {
                Failure { path: path.to_path_buf(), error: error.to_string(), first: time, last: time, count: 1, stamp }
            }
        };
        self.put_json(&self.failures, key.as_bytes(), &f)?;
        Ok(f)
    }

    /// Whether `path` failed as it is now: its last failure recorded this
    /// stamp. Such a file is not read again until it changes.
    pub fn failed_as(&self, path: &Path, stamp: FileStamp) -> Result<bool, StoreError> {
        let key = path.to_string_lossy().into_owned();
        let f = self.get_json::<Failure>("failures", &self.failures, key.as_bytes())?;
        Ok(f.is_some_and(|f| f.stamp == Some(stamp)))
    }

    /// Makes the failed files that `retry` picks readable again (their
    /// records stay, for `/failures`, without the stamp that kept them from
    /// being read): for failures that were not the file's fault after all,
    /// such as steps refused by a template an operator has since replaced.
    /// Returns how many.
    pub fn retry_failures(&self, retry: impl Fn(&Failure) -> bool) -> Result<usize, StoreError> {
        let mut n = 0;
        for mut f in self.failures()? {
            if f.stamp.is_some() && retry(&f) {
                f.stamp = None;
                self.put_json(&self.failures, f.path.to_string_lossy().as_bytes(), &f)?;
                n += 1;
            }
        }
        Ok(n)
    }

    /// Every failed file, by path.
    pub fn failures(&self) -> Result<Vec<Failure>, StoreError> {
        self.all_json("failures", self.failures.iter())
    }

    /// Stores a variant's map (replacing an older record of the same
    /// component and connectivity).
    pub fn put_variant(&self, rec: &VariantRecord) -> Result<(), StoreError> {
        self.put_json(&self.variants, &key2(&rec.component, &rec.fingerprint), rec)
    }

    /// The variant of `component` with connectivity `fingerprint`.
    pub fn variant(&self, component: &str, fingerprint: &str) -> Result<Option<VariantRecord>, StoreError> {
        self.get_json("variants", &self.variants, &key2(component, fingerprint))
    }

    /// All variants of a component, by fingerprint.
    pub fn variants(&self, component: &str) -> Result<Vec<VariantRecord>, StoreError> {
        self.component_json("variants", &self.variants, component)
    }

    /// Replaces a component's template in one sled transaction (a crash
    /// leaves the old state or the new one, never a mix of latents made
    /// under two templates): stores `rec`, removes every variant of the
    /// component and its analysis, stores `variants`, overwrites each of
    /// `steps` (component, run, step, record) and removes `deleted` (run,
    /// step). Not flushed: the caller flushes.
    pub fn replace_template(
        &self,
        rec: &ComponentRecord,
        variants: &[VariantRecord],
        steps: &[(String, u64, StepRecord)],
        deleted: &[(String, u64)],
    ) -> Result<(), StoreError> {
        use sled::transaction::{ConflictableTransactionError, TransactionError};
        use sled::Transactional;
        let name = rec.name.as_str();
        let mut prefix = name.as_bytes().to_vec();
        prefix.push(0);
        let old_variants: Vec<sled::IVec> = self.sled(self.variants.scan_prefix(&prefix).keys().collect())?;
        let component = json_bytes(rec);
        let new_variants: Vec<(Vec<u8>, Vec<u8>)> =
            variants.iter().map(|v| (key2(&v.component, &v.fingerprint), json_bytes(v))).collect();
        let new_steps: Vec<(Vec<u8>, Vec<u8>)> =
            steps.iter().map(|(run, step, r)| (step_key(name, run, *step), encode_step(r))).collect();
        let result = (&self.components, &self.variants, &self.steps, &self.analysis).transaction(
            |(components, vars, stps, analysis)| {
                components.insert(name.as_bytes(), component.as_slice())?;
                for k in &old_variants {
                    vars.remove(k)?;
                }
                for (k, v) in &new_variants {
                    vars.insert(k.as_slice(), v.as_slice())?;
                }
                for (k, v) in &new_steps {
                    stps.insert(k.as_slice(), v.as_slice())?;
                }
                for (run, step) in deleted {
                    stps.remove(step_key(name, run, *step))?;
                }
                analysis.remove(name.as_bytes())?;
                Ok::<(), ConflictableTransactionError<std::convert::Infallible>>(())
            },
        );
        match result {
            Ok(()) => Ok(()),
            Err(TransactionError::Storage(source)) => Err(StoreError::Sled { path: self.path.clone(), source }),
            Err(TransactionError::Abort(never)) => match never {},
        }
    }

    /// Writes everything to disk. The pipeline calls it after each batch
    /// of steps: only then does a step count as ingested across a crash.
    pub fn flush(&self) -> Result<(), StoreError> {
        self.sled(self.db.flush())?;
        Ok(())
    }
}

/// A component record in the bytes the store keeps it as (its versioned
/// JSON), for a store of components elsewhere: the cluster's template
/// bucket holds the same bytes, so a template reads back as it would here.
pub fn component_bytes(rec: &ComponentRecord) -> Vec<u8> {
    json_bytes(rec)
}

/// The component record in `bytes` ([`component_bytes`]); `key` names it
/// in the error of a record of another schema or a corrupt one.
pub fn component_from_bytes(key: &str, bytes: &[u8]) -> Result<ComponentRecord, StoreError> {
    decode_json("components", key.as_bytes(), bytes)
}

/// A step record in the bytes the store keeps it as (its binary form), for
/// the cluster's latents bucket.
pub fn step_bytes(rec: &StepRecord) -> Vec<u8> {
    encode_step(rec)
}

/// The step record in `bytes` ([`step_bytes`]); `key` names it in errors.
pub fn step_from_bytes(key: &str, bytes: &[u8]) -> Result<StepRecord, StoreError> {
    decode_step(key.as_bytes(), bytes)
}

/// A JSON record in its envelope, as stored.
fn json_bytes<T: Serialize>(record: &T) -> Vec<u8> {
    serde_json::to_vec(&Envelope { v: SCHEMA, record }).expect("records serialise")
}

fn decode_json<T: DeserializeOwned>(tree: &'static str, key: &[u8], bytes: &[u8]) -> Result<T, StoreError> {
    #[derive(Deserialize)]
    struct Version {
        v: u32,
    }
    let corrupt = |e: serde_json::Error| StoreError::Corrupt { tree, key: show(key), msg: e.to_string() };
    let v: Version = serde_json::from_slice(bytes).map_err(corrupt)?;
    if v.v != SCHEMA {
        return Err(StoreError::Version { tree, key: show(key), found: v.v, expected: SCHEMA });
    }
    let e: Envelope<T> = serde_json::from_slice(bytes).map_err(corrupt)?;
    Ok(e.record)
}

/// Binary step record: `[version u8][latents u32][f32 LE ...][size u64]
/// [mtime i64][path u32][path bytes]` — latents are most of the store, so
/// they are not written as JSON text.
fn encode_step(rec: &StepRecord) -> Vec<u8> {
    let path = rec.source.to_string_lossy();
    let mut out = Vec::with_capacity(1 + 4 + 4 * rec.latents.len() + 8 + 8 + 4 + path.len());
    out.push(SCHEMA as u8);
    out.extend_from_slice(&(rec.latents.len() as u32).to_le_bytes());
    for v in &rec.latents {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out.extend_from_slice(&rec.size.to_le_bytes());
    out.extend_from_slice(&rec.mtime_ns.to_le_bytes());
    out.extend_from_slice(&(path.len() as u32).to_le_bytes());
    out.extend_from_slice(path.as_bytes());
    // Optional tail, added after schema 1's first records: records without
    // it read as None, so no stored step needs rewriting.
    if rec.time.is_some() || rec.deleted_area.is_some() {
        out.push(STEP_TAIL);
        out.extend_from_slice(&rec.time.unwrap_or(f64::NAN).to_le_bytes());
        out.extend_from_slice(&rec.deleted_area.unwrap_or(f64::NAN).to_le_bytes());
    }
    out
}

/// Tag of the step record's optional tail (time, deleted area).
const STEP_TAIL: u8 = 1;

fn decode_step(key: &[u8], b: &[u8]) -> Result<StepRecord, StoreError> {
    let corrupt = |msg: &str| StoreError::Corrupt { tree: "steps", key: show(key), msg: msg.to_string() };
    let (&version, mut rest) = b.split_first().ok_or_else(|| corrupt("empty record"))?;
    if version as u32 != SCHEMA {
        return Err(StoreError::Version { tree: "steps", key: show(key), found: version as u32, expected: SCHEMA });
    }
    let mut take = |n: usize| -> Result<&[u8], StoreError> {
        if rest.len() < n {
            return Err(corrupt("record too short"));
        }
        let (head, tail) = rest.split_at(n);
        rest = tail;
        Ok(head)
    };
    let n = u32::from_le_bytes(take(4)?.try_into().expect("4 bytes")) as usize;
    let latents = take(4 * n)?.chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes"))).collect();
    let size = u64::from_le_bytes(take(8)?.try_into().expect("8 bytes"));
    let mtime_ns = i64::from_le_bytes(take(8)?.try_into().expect("8 bytes"));
    let len = u32::from_le_bytes(take(4)?.try_into().expect("4 bytes")) as usize;
    let source = PathBuf::from(String::from_utf8_lossy(take(len)?).into_owned());
    let (mut time, mut deleted_area) = (None, None);
    if !rest.is_empty() {
        if rest[0] != STEP_TAIL || rest.len() != 17 {
            return Err(corrupt("unknown bytes after the source path"));
        }
        let f = |b: &[u8]| Some(f64::from_le_bytes(b.try_into().expect("8 bytes"))).filter(|v| !v.is_nan());
        time = f(&rest[1..9]);
        deleted_area = f(&rest[9..17]);
    }
    Ok(StepRecord { latents, size, mtime_ns, source, time, deleted_area })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::component::Frame;
    use crate::semireg::variant::Agreement;

    fn step(v: f32) -> StepRecord {
        StepRecord {
            latents: vec![v, -v, 0.5],
            size: 120,
            mtime_ns: -7,
            source: PathBuf::from("/r/run-1/rail/step-002.obj"),
            time: None,
            deleted_area: None,
        }
    }

    fn component() -> ComponentRecord {
        ComponentRecord {
            name: "rail".into(),
            reference: PathBuf::from("/r/run-0/rail/step-000.obj"),
            level: 1,
            base_positions: vec![[0.0; 3], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]],
            base_faces: vec![[0, 1, 2]],
            rest_positions: vec![[0.0; 3]; 6],
            rest_faces: vec![[0, 3, 5], [3, 1, 4], [5, 4, 2], [3, 4, 5]],
            map: Some(vec![1, 2, 3]),
            frame: Frame { centre: [0.5, 0.5, 0.0], scale: 2.0 },
            created: 1,
        }
    }

    fn analysis() -> AnalysisRecord {
        AnalysisRecord {
            runs: vec!["run-1".into(), "run-10".into()],
            latest_run: Some("run-10".into()),
            branches: BranchesRecord {
                count: 2,
                labels: vec![0, 1],
                distance: vec![0.5, 0.25],
                nearest_other: vec![7.0, 8.0],
                radius: vec![1.0, 2.0],
                candidates: Vec::new(),
                silhouette: Some(0.5),
                dims: 2,
                explained: 0.99,
            },
            scores: None,
            headline: None,
        }
    }

    #[test]
    fn record_bytes_read_back_as_the_store_keeps_them() {
        let c = component();
        assert_eq!(component_from_bytes("rail", &component_bytes(&c)).unwrap(), c);
        assert_eq!(component_bytes(&c), json_bytes(&c));
        let s = StepRecord { time: Some(0.25), deleted_area: None, ..step(1.5) };
        assert_eq!(step_from_bytes("rail/run-1/2", &step_bytes(&s)).unwrap(), s);
        let e = step_from_bytes("rail/run-1/2", &step_bytes(&s)[..9]).unwrap_err().to_string();
        assert_eq!(e, "store record steps/rail/run-1/2: record too short");
        let e = component_from_bytes("rail", br#"{"v":2,"record":{}}"#).unwrap_err().to_string();
        assert_eq!(e, "store record components/rail: schema version 2, this cosma reads 1");
    }

    #[test]
    fn a_store_closed_by_another_thread_opens_once_its_lock_is_free() {
        let dir = tempfile::tempdir().unwrap();
        let held = Store::open(dir.path()).unwrap();
        // Open while held: it fails, and only after waiting.
        let t = std::time::Instant::now();
        let e = open_waiting_for_lock(dir.path(), std::time::Duration::from_millis(100)).unwrap_err();
        assert!(t.elapsed() >= std::time::Duration::from_millis(100));
        assert!(e.to_string().contains("could not acquire lock"), "{e}");
        // Released 50 ms into the wait: the open succeeds.
        let closer = std::thread::spawn(move || {
            std::thread::sleep(std::time::Duration::from_millis(50));
            drop(held);
        });
        let s = Store::open(dir.path()).unwrap();
        closer.join().unwrap();
        assert!(s.component("rail").unwrap().is_none());
    }

    #[test]
    fn records_round_trip_and_survive_reopening() {
        let dir = tempfile::tempdir().unwrap();
        {
            let s = Store::open(dir.path()).unwrap();
            s.put_component(&component()).unwrap();
            s.put_run("rail", &RunRecord::new("run-1")).unwrap();
            assert!(s.put_step("rail", "run-1", 2, &step(1.0)).unwrap());
            assert!(s.put_step("rail", "run-1", 10, &step(2.0)).unwrap());
            assert!(s.put_step("rail", "run-10", 0, &step(3.0)).unwrap());
            s.put_analysis("rail", &analysis()).unwrap();
            s.flush().unwrap();
        }
        let s = Store::open(dir.path()).unwrap();
        assert_eq!(s.component("rail").unwrap().unwrap(), component());
        assert_eq!(s.component_names().unwrap(), vec!["rail"]);
        assert!(s.component("beam").unwrap().is_none());
        assert_eq!(s.runs("rail").unwrap().len(), 1);
        // Steps of one run only (not run-10), in numeric order.
        let steps = s.steps("rail", "run-1").unwrap();
        assert_eq!(steps.iter().map(|(k, _)| *k).collect::<Vec<_>>(), vec![2, 10]);
        assert_eq!(steps[0].1, step(1.0));
        assert_eq!(s.num_steps(), 3);
        assert_eq!((s.count_steps("rail", "run-1").unwrap(), s.count_steps("rail", "run-").unwrap()), (2, 0));
        assert_eq!(s.analysis("rail").unwrap().unwrap(), analysis());
    }

    #[test]
    fn a_step_is_stored_once() {
        let dir = tempfile::tempdir().unwrap();
        let s = Store::open(dir.path()).unwrap();
        assert!(!s.has_step("rail", "r", 4).unwrap());
        assert!(s.put_step("rail", "r", 4, &step(1.0)).unwrap());
        assert!(!s.put_step("rail", "r", 4, &step(9.0)).unwrap());
        assert!(s.has_step("rail", "r", 4).unwrap());
        assert_eq!(s.last_step("rail", "r").unwrap(), s.steps("rail", "r").unwrap().last().map(|(k, _)| *k));
        assert_eq!(s.last_step("rail", "nobody").unwrap(), None);
        assert_eq!(s.steps("rail", "r").unwrap()[0].1, step(1.0));
    }

    #[test]
    fn alerts_get_ascending_ids() {
        let dir = tempfile::tempdir().unwrap();
        let s = Store::open(dir.path()).unwrap();
        let a = Alert {
            id: 0,
            time: 5,
            component: "rail".into(),
            run: "run-7".into(),
            window: [8, 19],
            distance: 4.2,
            patches: vec![(3, [0.1, 0.2, 0.3], 2.5)],
            message: "new branch".into(),
            early: false,
            since: None,
            status: AlertStatus::Raised,
        };
        let (x, y) = (s.push_alert(&a).unwrap(), s.push_alert(&a).unwrap());
        assert!(y.id > x.id);
        assert_eq!(s.alerts().unwrap(), vec![x, y]);
    }

    #[test]
    fn a_file_that_fails_again_updates_its_record() {
        let dir = tempfile::tempdir().unwrap();
        let s = Store::open(dir.path().join("db")).unwrap();
        let p = Path::new("/runs/r1/rail/step-003.obj");
        let (old, new) = (FileStamp { size: 5, mtime_ns: 7 }, FileStamp { size: 6, mtime_ns: 8 });
        s.record_failure(p, "line 7: not a number", 10, Some(old)).unwrap();
        s.record_failure(Path::new("/runs/r1/rail/step-004.obj"), "truncated", 11, None).unwrap();
        assert!(s.failed_as(p, old).unwrap());
        let again = s.record_failure(p, "line 9: not a number", 20, Some(new)).unwrap();
        assert_eq!((again.first, again.last, again.count, again.stamp), (10, 20, 2, Some(new)));
        assert!(!s.failed_as(p, old).unwrap() && s.failed_as(p, new).unwrap(), "the last failure's stamp counts");
        assert!(!s.failed_as(Path::new("/runs/r1/rail/step-004.obj"), new).unwrap(), "no stamp: tried again");
        assert!(!s.failed_as(Path::new("/runs/other.obj"), new).unwrap());
        let all = s.failures().unwrap();
        assert_eq!(all.len(), 2);
        assert_eq!(all[0], again);
        assert_eq!(all[1].error, "truncated");
    }

    #[test]
    fn failures_picked_for_a_retry_lose_their_stamp_and_keep_their_record() {
        let dir = tempfile::tempdir().unwrap();
        let s = Store::open(dir.path().join("db")).unwrap();
        let st = FileStamp { size: 5, mtime_ns: 7 };
        let (rail, beam) = (Path::new("/runs/r1/rail/step-003.obj"), Path::new("/runs/r1/beam/step-003.obj"));
        s.record_failure(rail, "a new variant", 10, Some(st)).unwrap();
        s.record_failure(beam, "a new variant", 10, Some(st)).unwrap();
        let n = s.retry_failures(|f| f.path.parent().and_then(|d| d.file_name()) == Some("rail".as_ref())).unwrap();
        assert_eq!(n, 1);
        assert!(!s.failed_as(rail, st).unwrap() && s.failed_as(beam, st).unwrap());
        assert_eq!(s.failures().unwrap().len(), 2, "the records stay");
        assert_eq!(s.retry_failures(|_| true).unwrap(), 1, "only stamped ones count");
    }

    #[test]
    fn a_failure_record_of_an_older_store_has_no_stamp() {
        let old = r#"{"path":"/runs/r1/rail/step-003.obj","error":"bad","first":1,"last":2,"count":2}"#;
        let f: Failure = serde_json::from_str(old).unwrap();
        assert_eq!((f.stamp, f.count), (None, 2));
        let t = std::time::UNIX_EPOCH + std::time::Duration::new(3, 4);
        assert_eq!(FileStamp::new(9, t), Some(FileStamp { size: 9, mtime_ns: 3_000_000_004 }));
        assert_eq!(FileStamp::new(9, std::time::UNIX_EPOCH - std::time::Duration::from_secs(1)), None);
    }

    #[test]
    fn variants_are_kept_per_component_and_connectivity() {
        use crate::semireg::variant::Distances;
        let dir = tempfile::tempdir().unwrap();
        let d = |max| Distances { max, mean: max / 2.0, count: 6 };
        let v = |component: &str, fingerprint: &str, max| VariantRecord {
            component: component.into(),
            fingerprint: fingerprint.into(),
            run: "run-7".into(),
            source: PathBuf::from("/r/run-7/rail/step-000.obj"),
            map: vec![1, 2, 3],
            agreement: Agreement { diagonal: 2.0, template_to_mesh: d(max), mesh_to_template: d(0.0) },
            created: 3,
        };
        {
            let s = Store::open(dir.path()).unwrap();
            s.put_variant(&v("rail", "4v2fab", 0.01)).unwrap();
            s.put_variant(&v("rail", "5v3fcd", 0.5)).unwrap();
            s.put_variant(&v("rail-2", "4v2fab", 0.0)).unwrap();
            s.flush().unwrap();
        }
        let s = Store::open(dir.path()).unwrap();
        assert_eq!(s.variant("rail", "4v2fab").unwrap().unwrap(), v("rail", "4v2fab", 0.01));
        assert!(s.variant("rail", "9v9f00").unwrap().is_none());
        // Those of "rail" only, not "rail-2", by fingerprint.
        let all = s.variants("rail").unwrap();
        assert_eq!(all.iter().map(|r| r.fingerprint.as_str()).collect::<Vec<_>>(), vec!["4v2fab", "5v3fcd"]);
        s.variants.insert(key2("rail", "old"), br#"{"v": 0, "record": {}}"#.to_vec()).unwrap();
        assert!(matches!(s.variant("rail", "old"), Err(StoreError::Version { tree: "variants", found: 0, .. })));
    }

    #[test]
    fn replacing_a_template_rewrites_the_steps_and_drops_the_old_variants_and_analysis() {
        use crate::semireg::variant::Distances;
        let dir = tempfile::tempdir().unwrap();
        let d = Distances { max: 0.0, mean: 0.0, count: 6 };
        let v = |component: &str, fingerprint: &str| VariantRecord {
            component: component.into(),
            fingerprint: fingerprint.into(),
            run: "run-7".into(),
            source: PathBuf::from("/r/run-7/rail/step-000.obj"),
            map: vec![1, 2, 3],
            agreement: Agreement { diagonal: 2.0, template_to_mesh: d, mesh_to_template: d },
            created: 3,
        };
        let s = Store::open(dir.path()).unwrap();
        s.put_component(&component()).unwrap();
        s.put_variant(&v("rail", "old-1")).unwrap();
        s.put_variant(&v("rail", "old-2")).unwrap();
        s.put_variant(&v("rail-2", "kept")).unwrap();
        s.put_analysis("rail", &analysis()).unwrap();
        s.put_analysis("rail-2", &analysis()).unwrap();
        s.put_run("rail", &RunRecord::new("run-1")).unwrap();
        for step_no in 0..3 {
            s.put_step("rail", "run-1", step_no, &step(1.0)).unwrap();
        }
        s.put_step("rail-2", "run-1", 0, &step(1.0)).unwrap();

        let new = ComponentRecord { reference: PathBuf::from("/r/run-1/rail/step-000.obj"), ..component() };
        let steps = vec![("run-1".to_string(), 0, step(5.0)), ("run-1".to_string(), 2, step(6.0))];
        s.replace_template(&new, &[v("rail", "new")], &steps, &[("run-1".into(), 1)]).unwrap();

        assert_eq!(s.component("rail").unwrap().unwrap(), new);
        let fingerprints: Vec<String> = s.variants("rail").unwrap().into_iter().map(|v| v.fingerprint).collect();
        assert_eq!(fingerprints, vec!["new"]);
        assert_eq!(s.variants("rail-2").unwrap().len(), 1, "another component's variants stay");
        assert!(s.analysis("rail").unwrap().is_none());
        assert!(s.analysis("rail-2").unwrap().is_some(), "another component's analysis stays");
        let kept = s.steps("rail", "run-1").unwrap();
        assert_eq!(kept, vec![(0, step(5.0)), (2, step(6.0))]);
        assert_eq!(s.steps("rail-2", "run-1").unwrap(), vec![(0, step(1.0))]);
        assert_eq!(s.runs("rail").unwrap(), vec![RunRecord::new("run-1")], "runs are kept");
    }

    #[test]
    fn other_schema_versions_are_detected_not_misread() {
        let dir = tempfile::tempdir().unwrap();
        let s = Store::open(dir.path()).unwrap();
        s.components.insert("old", br#"{"v": 0, "record": {}}"#.to_vec()).unwrap();
        let err = s.component("old").unwrap_err().to_string();
        assert!(err.contains("components/old") && err.contains("schema version 0"), "{err}");
        let mut bytes = encode_step(&step(1.0));
        bytes[0] = 9;
        s.steps.insert(step_key("rail", "r", 1), bytes.clone()).unwrap();
        assert!(matches!(s.steps("rail", "r"), Err(StoreError::Version { found: 9, .. })));
        bytes[0] = SCHEMA as u8;
        bytes.truncate(10);
        s.steps.insert(step_key("rail", "r", 1), bytes).unwrap();
        assert!(s.steps("rail", "r").unwrap_err().to_string().contains("too short"));
    }

    #[test]
    fn a_second_open_of_the_same_store_is_an_error_naming_it() {
        let dir = tempfile::tempdir().unwrap();
        let _s = Store::open(dir.path()).unwrap();
        let err = Store::open(dir.path()).err().expect("locked").to_string();
        assert!(err.contains(&dir.path().display().to_string()), "{err}");
    }

    #[test]
    fn a_store_locked_by_another_process_says_so() {
        let dir = tempfile::tempdir().unwrap();
        let _held = Store::open(dir.path()).unwrap();
        let t = std::time::Instant::now();
        let err = Store::open(dir.path()).err().expect("locked");
        assert!(t.elapsed() >= LOCK_WAIT, "gave up before the wait");
        assert!(matches!(err, StoreError::Locked { .. }), "{err:?}");
        let msg = err.to_string();
        assert_eq!(
            msg,
            format!(
                "store {} is in use by another cosma process (the lock is held); stop it or use another store.path",
                dir.path().display()
            )
        );
        assert!(!msg.contains("WouldBlock") && !msg.contains("Os {"), "{msg}");
    }
}
