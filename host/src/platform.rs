//! The calls into the operating system that meander makes, in one place: the
//! host's name, whether a process lives, the limit of open files. Everything here works on every Unix
//! meander builds for (Linux and macOS).

/// This host's name (`localhost` if it cannot be read).
pub fn hostname() -> String {
    let mut buf = [0u8; 256];
    // SAFETY: gethostname writes at most buf.len() bytes into buf.
    let rc = unsafe { libc::gethostname(buf.as_mut_ptr().cast(), buf.len()) };
    let end = buf.iter().position(|&b| b == 0).unwrap_or(buf.len());
    match String::from_utf8_lossy(&buf[..end]).trim() {
        name if rc == 0 && !name.is_empty() => name.to_string(),
        _ => "localhost".into(),
    }
}

/// Whether process `pid` exists on this host (another user's counts).
pub fn process_alive(pid: i32) -> bool {
    // SAFETY: signal 0 only asks whether the process exists.
    pid > 0
        && (unsafe { libc::kill(pid, 0) } == 0 || std::io::Error::last_os_error().raw_os_error() == Some(libc::EPERM))
}

/// Raises this process's soft limit of open files to its hard limit: each worker's
/// connection takes a descriptor, and a login node's soft limit (often 1024) is far
/// below what it allows (often 2^19 or more). Where it cannot, the limit stays.
pub fn raise_open_files_limit() {
    // SAFETY: getrlimit/setrlimit on this process, with a struct they fill or read.
    unsafe {
        let mut r = libc::rlimit { rlim_cur: 0, rlim_max: 0 };
        if libc::getrlimit(libc::RLIMIT_NOFILE, &mut r) == 0 && r.rlim_cur < r.rlim_max {
            r.rlim_cur = r.rlim_max;
            libc::setrlimit(libc::RLIMIT_NOFILE, &r);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn this_host_has_a_name_and_this_process_lives() {
        assert!(!hostname().is_empty());
        assert!(process_alive(std::process::id() as i32));
        assert!(!process_alive(0) && !process_alive(-1));
    }
}
