"""DEM (discrete element method) on jax-md neighbour lists, run by the generic runner ``jaxsph.run``.

- ``contact``: normal laws (linear spring-dashpot, Hertz with Tsuji damping, clipped at 0), damping from the
  restitution (calibrated so the measured e equals the input, or the textbook formulas), Hertz-Mindlin no-slip
  tangential contact and the linear-ratio Cundall-Strack spring, both with a Coulomb limit, the Hertz oracle.
- ``contact_list``: the step's contacts as a list of fixed capacity, for the tangential law on contacts only
  (``DEMPhysics.contact_list``).
- ``walls``: analytic plane walls; fixed wall particles are ``Consts.fixed``.
- ``step``: ``DEMPhysics`` (static), ``DEMParams`` (traced), ``State``, ``Consts``, ``make_model`` (velocity
  Verlet), ``contact_duration`` / ``choose_dt`` (critical time step, refusal above t_c/20).
- ``validate``: ``validate_dem_impact``, ``sweep_dem_bounce``, ``run_dem_pile``, ``bench_dem`` for the CLI.
"""
