//! `tog_engine::fsutil`: atomic replacement and directory locks.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::fs::{self, File};
use std::path::Path;
use std::sync::{Arc, Barrier};

use tog_engine::fsutil::{is_stale_temp, replace_file, write_atomic, DirLock};
use tog_engine::EngineError;

fn names(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    v.sort();
    v
}

#[test]
fn write_atomic_creates_and_replaces_without_leftovers() {
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("out.json");
    write_atomic(&path, b"one").unwrap();
    assert_eq!(fs::read(&path).unwrap(), b"one");
    write_atomic(&path, b"two, longer").unwrap();
    assert_eq!(fs::read(&path).unwrap(), b"two, longer");
    replace_file(&path, b"3").unwrap();
    assert_eq!(fs::read(&path).unwrap(), b"3");
    assert_eq!(names(tmp.path()), ["out.json"]);
}

#[test]
fn a_failed_write_leaves_the_target_and_no_temporary() {
    let tmp = tempfile::tempdir().unwrap();
    // The target is a non-empty directory: the rename over it fails.
    let target = tmp.path().join("busy");
    fs::create_dir(&target).unwrap();
    fs::write(target.join("keep"), b"k").unwrap();
    let err = write_atomic(&target, b"new").unwrap_err();
    assert!(matches!(err, EngineError::Io { .. }), "{err}");
    assert!(err.to_string().contains("busy"), "{err}");
    assert_eq!(names(tmp.path()), ["busy"]);
    assert_eq!(fs::read(target.join("keep")).unwrap(), b"k");
    // A missing directory is an error naming it.
    let err = write_atomic(&tmp.path().join("none/x.json"), b"x").unwrap_err();
    assert!(err.to_string().contains("none"), "{err}");
}

#[test]
fn concurrent_writers_never_mix_their_bytes() {
    let tmp = tempfile::tempdir().unwrap();
    let path = Arc::new(tmp.path().join("m.json"));
    let n = 8;
    let barrier = Arc::new(Barrier::new(n));
    let handles: Vec<_> = (0..n)
        .map(|k| {
            let (path, barrier) = (path.clone(), barrier.clone());
            std::thread::spawn(move || {
                // Distinct lengths and bytes: any interleaving would show.
                let doc = vec![b'a' + k as u8; 10_000 + 997 * k];
                barrier.wait();
                for _ in 0..20 {
                    write_atomic(&path, &doc).unwrap();
                }
            })
        })
        .collect();
    for h in handles {
        h.join().unwrap();
    }
    let got = fs::read(&*path).unwrap();
    let k = (got[0] - b'a') as usize;
    assert_eq!(got, vec![b'a' + k as u8; 10_000 + 997 * k]);
    assert_eq!(names(tmp.path()), ["m.json"]);
}

#[test]
fn stale_temporaries_are_recognized() {
    let tmp = tempfile::tempdir().unwrap();
    let target = tmp.path().join("kb.json");
    // A temporary as write_atomic names it, left by a killed writer.
    let left = tempfile::Builder::new()
        .prefix(".kb.json.")
        .suffix(".tmp")
        .tempfile_in(tmp.path())
        .unwrap()
        .into_temp_path()
        .keep()
        .unwrap();
    let name = left.file_name().unwrap().to_str().unwrap();
    assert!(is_stale_temp(name, &target));
    assert!(!is_stale_temp("kb.json", &target));
    assert!(!is_stale_temp(name, &tmp.path().join("report.json")));
}

#[test]
fn an_exclusive_lock_serialises_read_modify_write() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = Arc::new(tmp.path().to_path_buf());
    let counter = dir.join("counter");
    fs::write(&counter, b"0").unwrap();
    let (threads, each) = (6, 40);
    let handles: Vec<_> = (0..threads)
        .map(|_| {
            let dir = dir.clone();
            std::thread::spawn(move || {
                for _ in 0..each {
                    let _lock = DirLock::exclusive(&dir).unwrap();
                    let path = dir.join("counter");
                    let n: u64 = fs::read_to_string(&path).unwrap().parse().unwrap();
                    std::thread::yield_now();
                    write_atomic(&path, (n + 1).to_string().as_bytes()).unwrap();
                }
            })
        })
        .collect();
    for h in handles {
        h.join().unwrap();
    }
    let n: u64 = fs::read_to_string(&counter).unwrap().parse().unwrap();
    assert_eq!(n, threads * each);
    // On Unix the lock is on the directory itself: no file was created.
    #[cfg(unix)]
    assert_eq!(names(tmp.path()), ["counter"]);
}

#[cfg(unix)]
#[test]
fn shared_locks_coexist_and_exclude_an_exclusive_one() {
    let tmp = tempfile::tempdir().unwrap();
    let a = DirLock::shared(tmp.path()).unwrap();
    let b = DirLock::shared(tmp.path()).unwrap();
    assert_eq!(a.dir(), tmp.path());
    let probe = File::open(tmp.path()).unwrap();
    assert!(probe.try_lock().is_err(), "exclusive while shared is held");
    drop((a, b));
    probe.try_lock().unwrap();
    // Held exclusively elsewhere: a shared lock is refused too.
    let other = File::open(tmp.path()).unwrap();
    assert!(other.try_lock_shared().is_err());
    probe.unlock().unwrap();
    let ex = DirLock::exclusive(tmp.path()).unwrap();
    assert!(other.try_lock_shared().is_err());
    drop(ex);
    other.try_lock_shared().unwrap();
}

#[test]
fn a_missing_directory_cannot_be_locked() {
    let tmp = tempfile::tempdir().unwrap();
    let err = DirLock::exclusive(&tmp.path().join("absent")).unwrap_err();
    match err {
        EngineError::Io { source, .. } => {
            assert_eq!(source.kind(), std::io::ErrorKind::NotFound)
        }
        e => panic!("{e}"),
    }
}

#[cfg(unix)]
#[test]
fn a_directory_replaced_while_awaited_is_locked_anew() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("d");
    fs::create_dir(&dir).unwrap();
    let held = DirLock::exclusive(&dir).unwrap();
    let waiter = {
        let dir = dir.clone();
        std::thread::spawn(move || {
            let lock = DirLock::exclusive(&dir).unwrap();
            // What it holds is the directory the path names now.
            fs::write(dir.join("mine"), b"1").unwrap();
            drop(lock);
        })
    };
    std::thread::sleep(std::time::Duration::from_millis(100));
    fs::remove_dir(&dir).unwrap();
    fs::create_dir(&dir).unwrap();
    drop(held);
    waiter.join().unwrap();
    assert_eq!(names(&dir), ["mine"]);
}
