//! `arcrl`: the user-facing command (see the library for its subcommands).

fn main() -> anyhow::Result<()> {
    arcrl_deploy::main()
}
