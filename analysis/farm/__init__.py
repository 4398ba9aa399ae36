"""Process orchestration: many validation servers as local processes or compose
services (:mod:`.topology`) and the race processes' fork server (:mod:`.warmup`)."""
