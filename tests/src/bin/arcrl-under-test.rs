//! The `arcrl` command as the system tests run it (the same library as `deploy`'s binary).

fn main() -> anyhow::Result<()> {
    arcrl_deploy::main()
}
