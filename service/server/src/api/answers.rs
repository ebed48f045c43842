//! Site answers converted once per hazard assessment and shared by every query: the ranked
//! landing sites on the wire (GetLandingSite, WatchSites, `/api/v1/site`), their canonical
//! JSON per `top_k` (`/api/v1/site`) and each site's egress path (GetEgressPath,
//! `/api/v1/egress`).
//!
//! [`SiteAnswers`] holds the newest assessment's answers, keyed by the identity of its
//! `Arc<HazardSnapshot>` (every snapshot between two assessments shares that `Arc`; each new
//! assessment is a new one). The key is a `Weak`: the cache never keeps an old assessment's
//! layers alive, and while it is held the address cannot be reused by a newer assessment. The
//! first query after a new assessment converts the whole ranking (a few µs); every other query
//! takes the shared [`Ranked`] under a short lock and copies out the `top_k` it asks for. The
//! answers are the ones [`super::landing_sites_wire`], [`super::sites`] and
//! `outputs::egress_path` give, field for field.

use std::sync::{Arc, Mutex, MutexGuard, OnceLock, PoisonError, Weak};

use axum::body::Bytes;
use pinpoint_proto::convert::outputs;
use pinpoint_proto::{json as pjson, v1};

use crate::snapshot::{HazardSnapshot, Snapshot};

/// The protobuf full name of the sites answer (for its canonical JSON).
pub const LANDING_SITES: &str = "pinpoint.v1.LandingSites";

/// How many `top_k` JSON answers one assessment keeps (further ones are built per request).
const JSON_ANSWERS_KEPT: usize = 8;

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

/// The newest assessment's answers, built on the first query after it arrives.
#[derive(Debug, Default)]
pub struct SiteAnswers {
    newest: Mutex<Option<Arc<Ranked>>>,
}

/// One assessment's answers.
#[derive(Debug)]
pub struct Ranked {
    key: Weak<HazardSnapshot>,
    t_ns: u64,
    /// Every ranked site on the wire, or why there is none.
    answer: Result<Vec<v1::LandingSite>, String>,
    /// Each site's egress path (None: the egress check is off), converted on first use.
    egress: Box<[OnceLock<Option<v1::EgressPath>>]>,
    /// Canonical JSON of the best `k` sites, by `k` (at most the number of sites).
    json: Mutex<Vec<(usize, Bytes)>>,
}

impl Ranked {
    fn build(h: &Arc<HazardSnapshot>) -> Self {
        let sites = &h.assessment.selection.sites;
        let answer = match super::no_site_reason(h) {
            Some(reason) => Err(reason),
            None => Ok(sites.iter().map(outputs::landing_site).collect()),
        };
        Ranked {
            key: Arc::downgrade(h),
            t_ns: h.t_ns,
            answer,
            egress: sites.iter().map(|_| OnceLock::new()).collect(),
            json: Mutex::new(Vec::new()),
        }
    }

    fn is_of(&self, h: &Arc<HazardSnapshot>) -> bool {
        std::ptr::eq(self.key.as_ptr(), Arc::as_ptr(h))
    }
}

impl SiteAnswers {
    pub fn new() -> Self {
        SiteAnswers::default()
    }

    /// The ranked sites of the snapshot's newest assessment, or why there are none (the
    /// reasons [`super::sites`] gives).
    pub fn sites(&self, s: &Snapshot) -> Result<Sites, String> {
        let h = s.hazard.as_ref().map_err(|u| u.reason.clone())?;
        let ranked = self.ranked(h);
        match &ranked.answer {
            Ok(_) => Ok(Sites {
                hazard: h.clone(),
                ranked,
            }),
            Err(reason) => Err(reason.clone()),
        }
    }

    /// The answers of `h`: the cached ones, or new ones (kept unless the cache holds a newer
    /// assessment, so a query still reading an older snapshot does not evict it).
    fn ranked(&self, h: &Arc<HazardSnapshot>) -> Arc<Ranked> {
        let mut newest = lock(&self.newest);
        if let Some(r) = newest.as_ref().filter(|r| r.is_of(h)) {
            return r.clone();
        }
        let built = Arc::new(Ranked::build(h));
        let older = newest
            .as_ref()
            .is_some_and(|r| r.key.strong_count() > 0 && r.t_ns > h.t_ns);
        if !older {
            *newest = Some(built.clone());
        }
        built
    }
}

/// An assessment with at least one site, and its converted answers.
#[derive(Debug, Clone)]
pub struct Sites {
    hazard: Arc<HazardSnapshot>,
    ranked: Arc<Ranked>,
}

/// Why an egress path cannot be given.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EgressError {
    /// No site of that rank; there are `sites` ranked sites.
    NoSuchRank { sites: usize },
    /// The egress check is off (hazard.egress_m = 0): no path was planned.
    NotPlanned,
}

impl Sites {
    /// The assessment these sites come from.
    pub fn hazard(&self) -> &Arc<HazardSnapshot> {
        &self.hazard
    }

    /// The DEM time of the assessment.
    pub fn t_ns(&self) -> u64 {
        self.ranked.t_ns
    }

    fn all(&self) -> &[v1::LandingSite] {
        self.ranked.answer.as_deref().unwrap_or_default()
    }

    /// The best `top_k` sites on the wire (as [`super::landing_sites_wire`]).
    pub fn top(&self, top_k: usize) -> v1::LandingSites {
        v1::LandingSites {
            sites: self.all().iter().take(top_k).cloned().collect(),
            t_ns: self.ranked.t_ns,
        }
    }

    /// The canonical JSON of [`Sites::top`], serialized (the body `axum::Json` would write).
    pub fn top_json(&self, top_k: usize) -> Result<Bytes, pjson::JsonError> {
        let k = top_k.min(self.all().len());
        if let Some((_, b)) = lock(&self.ranked.json).iter().find(|(n, _)| *n == k) {
            return Ok(b.clone());
        }
        let value = pjson::to_json(LANDING_SITES, &self.top(k))?;
        let body = Bytes::from(value.to_string());
        let mut kept = lock(&self.ranked.json);
        if kept.len() < JSON_ANSWERS_KEPT && !kept.iter().any(|(n, _)| *n == k) {
            kept.push((k, body.clone()));
        }
        Ok(body)
    }

    /// The egress path of the site of rank `rank` (0 is the best), as `outputs::egress_path`.
    pub fn egress_path(&self, rank: usize) -> Result<v1::EgressPath, EgressError> {
        let sites = &self.hazard.assessment.selection.sites;
        let (Some(site), Some(slot)) = (sites.get(rank), self.ranked.egress.get(rank)) else {
            return Err(EgressError::NoSuchRank { sites: sites.len() });
        };
        slot.get_or_init(|| outputs::egress_path(site, &self.hazard.assessment.layers))
            .clone()
            .ok_or(EgressError::NotPlanned)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pinpoint_core::hazard::LanderModel;
    use pinpoint_core::hazard::layers::HazardInput;
    use pinpoint_core::hazard::sites::SiteRequest;
    use pinpoint_core::planning::RoverModel;
    use pinpoint_core::state::LanderState;
    use pinpoint_core::terrain::GridGeometry;

    /// The assessment of a gently undulating plain, with up to 3 sites and 30 m egress paths.
    fn assessment() -> pinpoint_core::hazard::Assessment {
        let g = GridGeometry::centred(0.0, 0.0, 0.5, 96, 96).unwrap_or_else(|e| panic!("{e}"));
        let mut z = Vec::with_capacity(g.len());
        for row in 0..g.rows {
            for col in 0..g.cols {
                let (e, n) = g.cell_centre(row, col);
                z.push((0.3 * (e / 40.0).sin() + 0.2 * (n / 55.0).cos()) as f32);
            }
        }
        let input = HazardInput {
            elevation_m: &z,
            geometry: &g,
            sigma_m: None,
            suns: &[],
        };
        let request = SiteRequest {
            top_k: 3,
            ..SiteRequest::default()
        };
        pinpoint_core::hazard::assess(
            &input,
            &LanderModel::default(),
            &RoverModel::default(),
            &request,
            20.0,
            None,
        )
        .unwrap_or_else(|e| panic!("{e}"))
    }

    fn with_hazard(seq: u64, h: &Arc<HazardSnapshot>) -> Snapshot {
        let mut s = Snapshot::initial(LanderState::empty("x", vec![]));
        s.seq = seq;
        s.hazard = Ok(h.clone());
        s
    }

    fn json_of(m: &v1::LandingSites) -> Bytes {
        let v = pjson::to_json(LANDING_SITES, m).unwrap_or_else(|e| panic!("{e}"));
        Bytes::from(serde_json::to_vec(&v).unwrap_or_else(|e| panic!("{e}")))
    }

    #[test]
    fn answers_are_today_s_and_change_with_a_new_assessment() {
        let answers = SiteAnswers::new();
        let first = Arc::new(HazardSnapshot {
            assessment: assessment(),
            t_ns: 1_000,
            compute_s: 0.1,
        });
        assert!(first.assessment.selection.sites.len() >= 2, "{first:?}");
        let s1 = with_hazard(1, &first);
        for top_k in [1, 2, 5, usize::MAX] {
            let got = answers
                .sites(&s1)
                .unwrap_or_else(|e| panic!("{e}"))
                .top(top_k);
            assert_eq!(got, super::super::landing_sites_wire(&first, top_k));
        }
        // Later snapshots of the same assessment share the converted answer.
        let a = answers.sites(&s1).unwrap_or_else(|e| panic!("{e}"));
        let b = answers
            .sites(&with_hazard(2, &first))
            .unwrap_or_else(|e| panic!("{e}"));
        assert!(Arc::ptr_eq(&a.ranked, &b.ranked));
        let json = a.top_json(5).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(json, json_of(&super::super::landing_sites_wire(&first, 5)));
        assert_eq!(b.top_json(5).ok(), Some(json.clone()));
        for rank in 0..first.assessment.selection.sites.len() {
            let site = &first.assessment.selection.sites[rank];
            assert_eq!(
                a.egress_path(rank).ok(),
                outputs::egress_path(site, &first.assessment.layers)
            );
        }
        let n = first.assessment.selection.sites.len();
        assert_eq!(a.egress_path(n), Err(EgressError::NoSuchRank { sites: n }));

        // A new assessment (new DEM time, the best site gone): a new answer.
        let mut next = first.assessment.clone();
        next.selection.sites.remove(0);
        let second = Arc::new(HazardSnapshot {
            assessment: next,
            t_ns: 2_000,
            compute_s: 0.1,
        });
        let c = answers
            .sites(&with_hazard(3, &second))
            .unwrap_or_else(|e| panic!("{e}"));
        assert!(!Arc::ptr_eq(&a.ranked, &c.ranked));
        assert_eq!(c.t_ns(), 2_000);
        assert_eq!(c.top(5), super::super::landing_sites_wire(&second, 5));
        assert_ne!(c.top(1), a.top(1));
        assert_eq!(
            c.top_json(5).ok(),
            Some(json_of(&super::super::landing_sites_wire(&second, 5)))
        );
        assert_ne!(c.top_json(5).ok(), Some(json));
        // A query still on the older snapshot gets the older answer, not the cached newer one,
        // and does not evict it.
        assert_eq!(
            answers.sites(&s1).map(|s| s.top(1)).ok(),
            Some(super::super::landing_sites_wire(&first, 1))
        );
        let d = answers
            .sites(&with_hazard(4, &second))
            .unwrap_or_else(|e| panic!("{e}"));
        assert!(Arc::ptr_eq(&c.ranked, &d.ranked));
    }

    #[test]
    fn unavailable_answers_keep_their_reasons() {
        let answers = SiteAnswers::new();
        let s = Snapshot::initial(LanderState::empty("x", vec![]));
        assert_eq!(answers.sites(&s).err(), super::super::sites(&s).err());
        let mut none = assessment();
        none.selection.sites.clear();
        none.selection.reasons = vec!["too steep".into(), "too rough".into()];
        let h = Arc::new(HazardSnapshot {
            assessment: none,
            t_ns: 5,
            compute_s: 0.0,
        });
        let s = with_hazard(1, &h);
        let reason = answers.sites(&s).err();
        assert_eq!(reason, super::super::sites(&s).err());
        assert_eq!(
            reason.as_deref(),
            Some("no feasible landing site on the newest DEM: too steep; too rough")
        );
        // Cached: the same reason again.
        assert_eq!(answers.sites(&s).err(), reason);
    }
}
