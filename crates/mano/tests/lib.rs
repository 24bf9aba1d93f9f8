//! flowhoi-mano against smplx on MANO-format fixtures (`scripts/make_mano_fixtures.py`).
#![allow(clippy::unwrap_used, clippy::panic, missing_docs, unreachable_pub)]

mod reference;
