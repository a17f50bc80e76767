// #[cfg(test)]: this whole file is test code (declared `#[cfg(test)] mod tests;` in its parent).
use super::atomic::{temp_owner, temp_path, this_host};
use super::entry::{write_entry, KIND_OUTPUTS, LEGACY_FORMAT};
use super::*;
use crate::port::PortType;
use crate::registry::Registry;

/// An entry of the older format (no manifest) is still a hit: decoded whole, then rewritten so that the
/// next hit reads the manifest only.
#[test]
fn a_format_2_entry_is_read_and_migrated() {
    #[derive(serde::Serialize)]
    struct Old {
        outputs: Vec<(String, PortType, Vec<u8>)>,
        written: Vec<(String, Digest)>,
        read: Vec<(String, Digest)>,
    }
    let dir = tempfile::tempdir().unwrap();
    let cache = Cache::with_disk(dir.path());
    let reg = Registry::new();
    let key = Digest::of(b"k");
    let (v, bytes) = Value::encode(crate::port::Scalar(2.5)).unwrap();
    let payload = bincode::serialize(&Old {
        outputs: vec![("out".into(), PortType::Scalar, bytes)],
        written: vec![],
        read: vec![],
    })
    .unwrap();
    let path = cache.disk_entry_path(&key).unwrap();
    write_entry(&path, KIND_OUTPUTS, &key, "Const", 1, &payload, &[]).unwrap();
    let mut b = fs::read(&path).unwrap();
    b[8..12].copy_from_slice(&LEGACY_FORMAT.to_le_bytes());
    fs::write(&path, &b).unwrap();

    let m = cache.get_manifest(&key, "Const", 1, &reg).unwrap();
    assert_eq!(m.outputs["out"].digest, v.digest());
    assert_eq!(m.loaded["out"].get::<crate::port::Scalar>().unwrap().0, 2.5);
    // Rewritten: now a manifest, and the value loads on its own.
    let m = cache.get_manifest(&key, "Const", 1, &reg).unwrap();
    assert!(m.loaded.is_empty());
    assert_eq!(&*m.outputs["out"].summary, "2.5");
    let back = cache.load_output(&key, "Const", 1, "out", &reg).unwrap();
    assert_eq!(back.digest(), v.digest());
    assert!(cache.corrupt_seen.lock().unwrap().is_empty());
}

#[test]
fn temp_names_are_recognised_and_swept() {
    assert_eq!(temp_owner(".a.glb.tmp123-4"), Some((123, None)));
    assert_eq!(temp_owner(".a.glb.tmp123"), Some((123, None)));
    assert_eq!(
        temp_owner(".a.glb.tmp123-4@node-7"),
        Some((123, Some("node-7")))
    );
    assert_eq!(temp_owner(".a.glb.tmp123-4@"), None);
    assert_eq!(
        temp_owner(".a@b.glb.tmp12-4@h.tmp"),
        Some((12, Some("h.tmp")))
    );
    assert_eq!(temp_owner(".a@b.glb.tmp12-4"), Some((12, None)));
    assert_eq!(temp_owner("a.glb.tmp123"), None);
    assert_eq!(temp_owner(".a.glb.tmpx"), None);
    assert_eq!(temp_owner(".a.glb.tmp1-"), None);
    assert_eq!(temp_owner(".tmp12"), None);
    let dir = tempfile::tempdir().unwrap();
    // A pid far above any real one (Linux's maximum is 2^22), here and in the old format (dead: removed); our
    // own (alive: kept); and a dead pid on another machine sharing the folder (its writer may be alive: kept).
    let dead = dir
        .path()
        .join(format!(".x.glb.tmp4294967-0@{}", this_host()));
    let dead_old = dir.path().join(".y.glb.tmp4294967-0");
    let mine = dir.path().join(format!(
        ".x.glb.tmp{}-9@{}",
        std::process::id(),
        this_host()
    ));
    let remote = dir.path().join(".x.glb.tmp4294967-3@another-node");
    let other = dir.path().join("x.glb");
    for p in [&dead, &dead_old, &mine, &remote, &other] {
        fs::write(p, b"t").unwrap();
    }
    let sub = dir.path().join("ab");
    fs::create_dir_all(&sub).unwrap();
    fs::write(sub.join(".k.t4d.tmp4294967-1"), b"t").unwrap();
    let removed = sweep_temps(dir.path(), 1);
    assert_eq!(removed.len(), 3, "{removed:?}");
    assert!(!dead.exists() && !dead_old.exists());
    assert!(mine.exists() && remote.exists() && other.exists());
    // Our own temporaries carry this host, and are recognised as ours.
    let t = temp_path(&dir.path().join("z.bin")).unwrap();
    let name = t.file_name().unwrap().to_string_lossy().into_owned();
    assert_eq!(
        temp_owner(&name),
        Some((std::process::id(), Some(this_host())))
    );
}

#[test]
fn a_failed_write_leaves_no_temp_and_two_writes_do_not_collide() {
    let dir = tempfile::tempdir().unwrap();
    // Renaming onto an existing folder fails: the temporary must go.
    let target = dir.path().join("occupied");
    fs::create_dir_all(target.join("inner")).unwrap();
    assert!(write_atomic(&target, b"x").is_err());
    let names: Vec<_> = fs::read_dir(dir.path())
        .unwrap()
        .flatten()
        .map(|e| e.file_name())
        .collect();
    assert_eq!(names.len(), 1, "{names:?}");
    // Many concurrent writers of one path all succeed.
    let p = dir.path().join("same.bin");
    std::thread::scope(|s| {
        for i in 0..8u8 {
            let p = &p;
            s.spawn(move || write_atomic(p, &[i; 1000]).unwrap());
        }
    });
    assert_eq!(fs::read(&p).unwrap().len(), 1000);
    // Several files at once.
    let (a, b) = (dir.path().join("a.glb"), dir.path().join("a.bvh"));
    write_atomic_all(&[(&a, b"glb"), (&b, b"bvh")]).unwrap();
    assert_eq!(fs::read(&a).unwrap(), b"glb");
    assert_eq!(fs::read(&b).unwrap(), b"bvh");
    assert!(write_atomic_all(&[(&a, b"new"), (&target, b"x")]).is_err());
    assert_eq!(
        fs::read(&a).unwrap(),
        b"glb",
        "nothing replaced when one write fails"
    );
}

/// Writers of one entry at once (here: threads with caches of their own, as processes on a cluster sharing
/// the folder) never let a reader see half an entry: every read is a miss or the whole, checked value.
#[test]
fn concurrent_writers_and_readers_of_one_entry() {
    let dir = tempfile::tempdir().unwrap();
    let key = Digest::of(b"shared node");
    let payload: Vec<u8> = (0..200_000u32).map(|i| (i % 251) as u8).collect();
    let bad = std::sync::atomic::AtomicUsize::new(0);
    std::thread::scope(|s| {
        for _ in 0..4 {
            s.spawn(|| {
                let c = Cache::with_disk(dir.path());
                for _ in 0..20 {
                    c.put_blob(&key, &payload).unwrap();
                }
            });
        }
        for _ in 0..4 {
            s.spawn(|| {
                for _ in 0..50 {
                    let c = Cache::with_disk(dir.path());
                    match c.get_blob(&key) {
                        Some(b) if b == payload => {}
                        Some(_) => {
                            bad.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
                        }
                        None => {}
                    }
                    if !c.corrupt_seen.lock().unwrap().is_empty() {
                        bad.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
                    }
                }
            });
        }
    });
    assert_eq!(bad.into_inner(), 0);
    let fresh = Cache::with_disk(dir.path());
    assert_eq!(fresh.get_blob(&key).as_deref(), Some(payload.as_slice()));
    // No temporary is left behind, and exactly one entry exists.
    let mut files = Vec::new();
    for d in fs::read_dir(dir.path()).unwrap().flatten() {
        for f in fs::read_dir(d.path()).unwrap().flatten() {
            files.push(f.file_name().to_string_lossy().into_owned());
        }
    }
    assert_eq!(files, vec![format!("{}.t4d", key.hex())], "{files:?}");
}

/// NICP's per-frame blobs carry their key: one copied over another's file is a miss, not the other frame.
#[test]
fn a_blob_copied_over_another_is_a_miss() {
    let dir = tempfile::tempdir().unwrap();
    let c = Cache::with_disk(dir.path());
    let (k1, k2) = (Digest::of(b"frame 1"), Digest::of(b"frame 2"));
    c.put_blob(&k1, b"one").unwrap();
    c.put_blob(&k2, b"two").unwrap();
    fs::copy(
        c.disk_entry_path(&k1).unwrap(),
        c.disk_entry_path(&k2).unwrap(),
    )
    .unwrap();
    let fresh = Cache::with_disk(dir.path());
    assert_eq!(fresh.get_blob(&k2), None);
    assert_eq!(fresh.get_blob(&k1).as_deref(), Some(&b"one"[..]));
    assert_eq!(fresh.corrupt_seen.lock().unwrap().len(), 1);
}

#[test]
fn blob_roundtrip_and_corruption() {
    let dir = tempfile::tempdir().unwrap();
    let c = Cache::with_disk(dir.path());
    let k = Digest::of(b"k");
    c.put_blob(&k, b"hello").unwrap();
    let c2 = Cache::with_disk(dir.path());
    assert_eq!(c2.get_blob(&k).as_deref(), Some(&b"hello"[..]));
    let p = c2.disk_entry_path(&k).unwrap();
    let mut b = fs::read(&p).unwrap();
    let last = b.len() - 1;
    b[last] ^= 1;
    fs::write(&p, &b).unwrap();
    let c3 = Cache::with_disk(dir.path());
    assert_eq!(c3.get_blob(&k), None);
    assert_eq!(c3.corrupt_seen.lock().unwrap().len(), 1);
}
