//! The simulation actor: steps many environments in lockstep with the newest policy and publishes trajectory batches over iceoryx2 (the actor/learner issue builds it).
