//! A real one-node Slurm cluster for a test: Debian's munged, slurmctld and
//! slurmd (installed by `launch/setup --tests`) started as this test's own
//! processes, with a generated `slurm.conf` and all their state in a temp
//! dir, and stopped by pid when the test ends.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// A running one-node cluster; stopped on drop.
pub struct Cluster {
    pub dir: tempfile::TempDir,
    daemons: Vec<(&'static str, Child)>,
}

/// The short host name slurmd registers as.
fn host() -> String {
    let name = pedigree_runtime::control::host_name();
    name.split('.').next().unwrap_or(&name).to_string()
}

fn need(program: &str) -> PathBuf {
    for dir in ["/usr/sbin", "/usr/bin", "/sbin", "/bin"] {
        let p = Path::new(dir).join(program);
        if p.exists() {
            return p;
        }
    }
    panic!("{program} is not installed: the Slurm tests need Debian's slurmctld, slurmd, slurm-client and munge (./launch/setup --tests installs them as root)");
}

impl Cluster {
    /// Starts munged, slurmctld and slurmd; returns once the node is idle.
    pub fn start() -> Cluster {
        let dir = tempfile::Builder::new().prefix("slurm-").tempdir().unwrap();
        let d = dir.path().to_path_buf();
        let d = d.as_path();
        for sub in ["state", "spool", "log"] {
            std::fs::create_dir(d.join(sub)).unwrap();
        }
        let key = d.join("munge.key");
        let out = Command::new(need("mungekey"))
            .arg("--create")
            .arg(format!("--keyfile={}", key.display()))
            .output()
            .unwrap();
        assert!(out.status.success(), "mungekey: {out:?}");
        let socket = d.join("munge.socket");
        let host = host();
        let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
        let p = |s: &str| d.join(s).display().to_string();
        let conf = format!(
            "ClusterName=pedigree-test
SlurmctldHost={host}(127.0.0.1)
SlurmUser=root
SlurmdUser=root
SlurmctldPort=16817
SlurmdPort=16818
AuthType=auth/munge
CredType=cred/munge
AuthInfo=socket={socket}
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/filetxt
JobCompLoc={jobcomp}
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
ReturnToService=2
KillWait=5
MinJobAge=2
MpiDefault=none
SchedulerParameters=batch_sched_delay=0
StateSaveLocation={state}
SlurmdSpoolDir={spool}
SlurmctldPidFile={ctld_pid}
SlurmdPidFile={d_pid}
SlurmctldLogFile={ctld_log}
SlurmdLogFile={d_log}
NodeName={host} NodeAddr=127.0.0.1 CPUs={cpus} State=UNKNOWN
PartitionName=debug Nodes={host} Default=YES MaxTime=INFINITE State=UP
",
            socket = socket.display(),
            jobcomp = p("log/jobcomp.txt"),
            state = p("state"),
            spool = p("spool"),
            ctld_pid = p("slurmctld.pid"),
            d_pid = p("slurmd.pid"),
            ctld_log = p("log/slurmctld.log"),
            d_log = p("log/slurmd.log"),
        );
        std::fs::write(d.join("slurm.conf"), conf).unwrap();
        let mut cluster = Cluster {
            dir,
            daemons: Vec::new(),
        };
        let daemon = |name: &'static str, args: Vec<String>| {
            let log = std::fs::File::create(d.join("log").join(format!("{name}.out"))).unwrap();
            let child = Command::new(need(name))
                .args(args)
                .env("SLURM_CONF", d.join("slurm.conf"))
                .stdin(Stdio::null())
                .stdout(log.try_clone().unwrap())
                .stderr(log)
                .spawn()
                .unwrap();
            (name, child)
        };
        cluster.daemons.push(daemon(
            "munged",
            vec![
                "-F".into(),
                "--force".into(),
                format!("--key-file={}", key.display()),
                format!("--socket={}", socket.display()),
                format!("--pid-file={}", p("munged.pid")),
                format!("--log-file={}", p("log/munged.log")),
                format!("--seed-file={}", p("munged.seed")),
            ],
        ));
        let deadline = Instant::now() + Duration::from_secs(20);
        while !socket.exists() {
            assert!(Instant::now() < deadline, "munged did not start");
            std::thread::sleep(Duration::from_millis(50));
        }
        let conf = d.join("slurm.conf").display().to_string();
        cluster.daemons.push(daemon(
            "slurmctld",
            vec!["-D".into(), "-i".into(), "-f".into(), conf.clone()],
        ));
        cluster.daemons.push(daemon(
            "slurmd",
            vec!["-D".into(), "-N".into(), host, "-f".into(), conf],
        ));
        let deadline = Instant::now() + Duration::from_secs(60);
        loop {
            let out = cluster
                .command("sinfo")
                .args(["-h", "-o", "%t"])
                .output()
                .unwrap();
            if String::from_utf8_lossy(&out.stdout).trim() == "idle" {
                break;
            }
            assert!(
                Instant::now() < deadline,
                "the Slurm node never became idle: {}",
                cluster.logs()
            );
            std::thread::sleep(Duration::from_millis(200));
        }
        cluster
    }

    /// The cluster's `slurm.conf` (what `SLURM_CONF` must name).
    pub fn conf(&self) -> PathBuf {
        self.dir.path().join("slurm.conf")
    }

    /// A Slurm client command (`sbatch`, `squeue`, …) of this cluster.
    pub fn command(&self, program: &str) -> Command {
        let mut c = Command::new(need(program));
        c.env("SLURM_CONF", self.conf());
        c
    }

    /// The live jobs' ids and states (`12_0 RUNNING` lines).
    pub fn queue(&self) -> String {
        let out = self
            .command("squeue")
            .args(["-h", "-r", "-o", "%i %T"])
            .output()
            .unwrap();
        assert!(out.status.success(), "squeue: {out:?}");
        String::from_utf8_lossy(&out.stdout).into_owned()
    }

    /// The daemons' logs, for a failure message.
    pub fn logs(&self) -> String {
        let mut text = String::new();
        for name in ["slurmctld.log", "slurmd.log", "munged.out", "slurmd.out"] {
            let log =
                std::fs::read_to_string(self.dir.path().join("log").join(name)).unwrap_or_default();
            let tail: Vec<&str> = log.lines().rev().take(15).collect();
            text += &format!("--- {name}\n");
            for l in tail.into_iter().rev() {
                text += l;
                text.push('\n');
            }
        }
        text
    }
}

impl Drop for Cluster {
    fn drop(&mut self) {
        // Jobs first, so no task outlives its cluster.
        let _ = self
            .command("scancel")
            .arg("--full")
            .arg("--user=root")
            .output();
        let deadline = Instant::now() + Duration::from_secs(15);
        while Instant::now() < deadline
            && self.command("squeue").arg("-h").output().is_ok_and(|o| {
                o.status.success() && !String::from_utf8_lossy(&o.stdout).trim().is_empty()
            })
        {
            std::thread::sleep(Duration::from_millis(200));
        }
        for (_, child) in self.daemons.iter_mut().rev() {
            // SAFETY: signalling our own child by pid.
            unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGTERM) };
            let deadline = Instant::now() + Duration::from_secs(10);
            while child.try_wait().ok().flatten().is_none() && Instant::now() < deadline {
                std::thread::sleep(Duration::from_millis(50));
            }
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}
