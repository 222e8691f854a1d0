from sieve._entry import main

raise SystemExit(main())
