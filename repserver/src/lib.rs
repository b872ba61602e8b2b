//! The representation server: refits ARC from fresh rollouts and serves φ(s) (the representation-server issue builds it).
