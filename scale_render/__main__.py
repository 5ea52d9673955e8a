from scale_render.cli import main

raise SystemExit(main())
