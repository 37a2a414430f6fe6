//! The zenoh loop: each queryable and subscriber feeds the state machine.

use super::*;
use crate::control::Security;
use crate::credentials::{self, Credentials, Role};
use crate::front;
use crate::strangers::StrangerLog;
use pedigree_evo::config::ControlAuth;
use pedigree_learn::folder_lock::FolderLock;

/// Runs `pedigree manager` until the run is complete and its workers have
/// gone (or `stop` is raised). Returns the run folder if the run is
/// complete: its report is the caller's (`pedigree-report`).
pub fn run(
    run: RunDefinition,
    opts: &ManagerOptions,
    stop: Arc<AtomicBool>,
) -> Result<Option<PathBuf>> {
    let cfg = run.config.clone();
    let dir = run_dir(&opts.out, &cfg);
    let listen = opts
        .listen
        .clone()
        .unwrap_or_else(|| cfg.control.listen.clone());
    cfg.control.check_listen(&listen).context("--listen")?;
    std::fs::create_dir_all(&dir).with_context(|| dir.display().to_string())?;
    // Before the store opens: two managers would both schedule the run.
    let _lock = FolderLock::acquire(&dir, "manager", Duration::ZERO)?;
    let credentials = match (&cfg.control.zenoh_config, cfg.control.auth) {
        (None, ControlAuth::Run) => {
            credentials::ensure(&dir, &cfg.name)?;
            Some(Credentials::load(
                &credentials::manager_dir(&dir),
                Role::Manager,
            )?)
        }
        _ => None,
    };
    let security = Security::of(
        cfg.control.zenoh_config.as_deref(),
        credentials.as_ref(),
        &cfg.name,
    );
    if matches!(security, Security::None) {
        eprintln!(
            "manager: control.auth = \"none\": anyone who reaches {listen} can read and write run {}",
            cfg.name
        );
    }
    let mut manager = Manager::open(run, &dir)?;
    eprintln!(
        "manager: run {} in {}, listening on {listen}",
        cfg.name,
        dir.display()
    );
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    if let Err(e) = rt.block_on(serve(
        &mut manager,
        &cfg.name,
        security,
        &listen,
        cfg.control.front_door,
        stop,
    )) {
        // SQLite rolled the failed change back: say so, and where to make room.
        return Err(match crate::disk::full_disk_hint(&dir, &format!("{e:#}")) {
            Some(hint) => e.context(format!("{hint} (the store is intact)")),
            None => e,
        });
    }
    Ok(manager.is_complete().then_some(dir))
}

async fn serve(
    m: &mut Manager,
    run: &str,
    security: Security<'_>,
    listen: &str,
    front_door: bool,
    stop: Arc<AtomicBool>,
) -> Result<()> {
    let keys = Keys::new(run);
    // Before the listener opens: it refuses strangers from its first second.
    let strangers = StrangerLog::install("manager");
    // A TLS endpoint gets a front door that keeps strangers from zenoh's
    // listener, which then listens on loopback only.
    let front = match front::public_address(listen).filter(|_| front_door) {
        Some(address) => Some(front::open(address, strangers.clone()).await?),
        None => None,
    };
    let zenoh_listen = front.as_ref().map_or(listen, |f| f.inner.as_str());
    let zcfg = control::session_config(security, Some(zenoh_listen), None)?;
    let session = control::open(zcfg, &format!("manager on {listen}")).await?;
    let z = |e: zenoh::Error| anyhow!("zenoh: {e}");
    let claim = session.declare_queryable(keys.claim()).await.map_err(z)?;
    let report = session.declare_queryable(keys.report()).await.map_err(z)?;
    let upload = session.declare_queryable(keys.upload()).await.map_err(z)?;
    let blobs = session.declare_queryable(keys.blobs()).await.map_err(z)?;
    let progress = session
        .declare_subscriber(keys.all_progress())
        .await
        .map_err(z)?;
    let workers = session
        .liveliness()
        .declare_subscriber(keys.workers())
        .history(true)
        .await
        .map_err(z)?;
    // Declared last: workers wait for it, so everything above is ready.
    let _token = session
        .liveliness()
        .declare_token(keys.manager())
        .await
        .map_err(z)?;
    let mut tick = tokio::time::interval(Duration::from_secs_f64(requests::TICK_S));
    let mut complete_since: Option<Instant> = None;
    let worker_prefix = format!("{}/", keys.workers().trim_end_matches("/*/*/*"));
    loop {
        if stop.load(Ordering::Relaxed) {
            eprintln!("manager: stopping (signal); the store holds the run");
            break;
        }
        if m.is_complete() {
            let since = *complete_since.get_or_insert_with(Instant::now);
            // Linger so every worker (even one still connecting) hears
            // `Done`, but not forever.
            let quiet = m.alive() == 0 && since.elapsed() > Duration::from_secs(3);
            if quiet || since.elapsed() > Duration::from_secs(30) {
                break;
            }
        }
        tokio::select! {
            q = claim.recv_async() => {
                let Ok(q) = q else { break };
                let reply = match decode_query::<ClaimRequest>(&q, MAX_CONTROL_BYTES) {
                    Ok(req) => m.claim(&req)?,
                    Err(e) => { m.dropped(&e); continue; }
                };
                let _ = q.reply(q.key_expr().clone(), wire::encode(&reply)).await;
            }
            q = report.recv_async() => {
                let Ok(q) = q else { break };
                let ack = match decode_query::<JobReport>(&q, MAX_CONTROL_BYTES) {
                    Ok(r) => m.report(&r)?,
                    Err(e) => { m.dropped(&e); continue; }
                };
                let _ = q.reply(q.key_expr().clone(), wire::encode(&ack)).await;
            }
            q = upload.recv_async() => {
                let Ok(q) = q else { break };
                let ack = match decode_query::<Upload>(&q, MAX_BLOB_BYTES) {
                    Ok(u) => m.upload(&u),
                    Err(e) => { m.dropped(&e); continue; }
                };
                let _ = q.reply(q.key_expr().clone(), wire::encode(&ack)).await;
            }
            q = blobs.recv_async() => {
                let Ok(q) = q else { break };
                let sha = q.key_expr().as_str().rsplit('/').next().unwrap_or("").to_string();
                let reply = m.blob(&sha);
                let _ = q.reply(q.key_expr().clone(), wire::encode(&reply)).await;
            }
            s = progress.recv_async() => {
                let Ok(s) = s else { break };
                match wire::decode::<Progress>(&s.payload().to_bytes(), MAX_CONTROL_BYTES) {
                    Ok(p) => m.progress(&p)?,
                    Err(e) => m.dropped(&e.into()),
                }
            }
            s = workers.recv_async() => {
                let Ok(s) = s else { break };
                let rest = s.key_expr().as_str().strip_prefix(&worker_prefix).unwrap_or("");
                let mut parts = rest.splitn(3, '/');
                let (id, session, incarnation) = (
                    parts.next().unwrap_or(""),
                    parts.next().unwrap_or(""),
                    parts.next().unwrap_or(""),
                );
                match s.kind() {
                    zenoh::sample::SampleKind::Put => m.worker_up(id, session, incarnation),
                    zenoh::sample::SampleKind::Delete => m.worker_down(id, session, incarnation)?,
                }
            }
            _ = tick.tick() => {
                m.tick()?;
                strangers.flush_if_due();
            }
        }
    }
    strangers.flush();
    drop(_token);
    session.close().await.map_err(z)?;
    drop(front);
    Ok(())
}

fn decode_query<T: serde::de::DeserializeOwned>(
    q: &zenoh::query::Query,
    limit: usize,
) -> Result<T> {
    let bytes = q
        .payload()
        .map(|p| p.to_bytes().into_owned())
        .unwrap_or_default();
    wire::decode(&bytes, limit).map_err(|e| anyhow!("query on {}: {e}", q.key_expr()))
}
