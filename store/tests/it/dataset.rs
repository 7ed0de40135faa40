//! Sealing into a dataset behind the `object_store` API (as on S3): files are PUT,
//! the manifest is written last and create-if-absent, and `check` reads them back.

use std::sync::Arc;

use crosswatch_store::{Dataset, Store};
use object_store::local::LocalFileSystem;

use super::{run, track};

#[test]
fn seal_into_an_object_store_dataset() {
    let dir = tempfile::tempdir().unwrap();
    let bucket = dir.path().join("bucket");
    std::fs::create_dir_all(&bucket).unwrap();
    let objects = Arc::new(LocalFileSystem::new_with_prefix(&bucket).unwrap());
    let dataset =
        Dataset::from_object_store(objects, "city/crosswatch", "s3://bucket/city/crosswatch")
            .unwrap();
    assert!(dataset.local_dir().is_none());

    let mut store = Store::open(&dir.path().join("store")).unwrap();
    store.set_dataset(dataset.clone());
    store
        .append_trajectory_import(&run("a", "h1"), &[track("1", 0.0, 3)])
        .unwrap();
    store
        .append_trajectory_import(&run("b", "h2"), &[track("1", 86_400.0, 4)])
        .unwrap();
    let sealed = store.seal().unwrap();
    assert_eq!(sealed.len(), 2);

    let manifests = dataset.manifests().unwrap();
    assert_eq!(manifests.len(), 1, "one manifest for the batch");
    let (name, manifest) = &manifests[0];
    assert!(name.starts_with("_manifest/trajectory_points-") && name.ends_with(".json"));
    let listed: Vec<_> = dataset.listed_segments("trajectory_points").unwrap();
    assert_eq!(
        listed.iter().map(|f| f.path.as_str()).collect::<Vec<_>>(),
        sealed.iter().map(|s| s.path.as_str()).collect::<Vec<_>>()
    );
    for f in &listed {
        let on_disk = bucket.join("city/crosswatch").join(&f.path);
        assert_eq!(std::fs::metadata(&on_disk).unwrap().len(), f.bytes, "{f:?}");
        assert_eq!(dataset.size_of(&f.path).unwrap(), Some(f.bytes));
    }
    assert_eq!(
        (
            listed[0].site.as_str(),
            listed[0].date.as_str(),
            listed[0].camera.as_str()
        ),
        ("a", "1970-01-01", "_none")
    );
    assert_eq!(
        (listed[1].site.as_str(), listed[1].date.as_str()),
        ("b", "1970-01-02")
    );
    assert!(
        !dir.path().join("store/segments").exists(),
        "nothing sealed into the store's own folder"
    );
    assert!(
        std::fs::read_dir(dir.path().join("store/.staging"))
            .unwrap()
            .next()
            .is_none(),
        "staged uploads are removed"
    );
    let check = store.check().unwrap();
    assert_eq!((check.segments, check.problems.len()), (2, 0));

    // The same manifest again (a retried seal) is a no-op; nothing new, no manifest.
    assert_eq!(dataset.put_manifest(manifest).unwrap(), *name);
    assert!(store.seal().unwrap().is_empty());
    assert_eq!(dataset.manifests().unwrap().len(), 1);

    // A damaged object is named by check.
    std::fs::write(bucket.join("city/crosswatch").join(&listed[0].path), b"x").unwrap();
    let check = store.check().unwrap();
    assert_eq!(check.problems.len(), 1);
    assert!(
        check.problems[0].what.contains("truncated"),
        "{:?}",
        check.problems
    );
}

#[test]
fn a_bad_dataset_url_is_refused_by_name() {
    for (url, why) in [
        ("ftp://host/x", "unsupported scheme"),
        ("s3:///no-bucket", "bucket"),
        ("file://relative", "absolute"),
    ] {
        let err = Dataset::open(url, &[]).unwrap_err().to_string();
        assert!(err.contains(url) && err.contains(why), "{url}: {err}");
    }
}

#[test]
fn an_s3_url_opens_an_s3_client_without_touching_the_network() {
    // Opening only configures the client; the first request is the first seal or read.
    let options = [("aws_region".to_owned(), "eu-west-1".to_owned())];
    let dataset = Dataset::open("s3://bucket/prefix", &options).unwrap();
    assert!(dataset.local_dir().is_none());
}
