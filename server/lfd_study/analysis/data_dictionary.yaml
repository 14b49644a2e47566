# The data dictionary of every export (CSV, Parquet, the SQLite copy, LeRobot).
#
# One entry per column of every exported table. Stored columns take their type from the
# database model (lfd_study/db/models.py); columns the export adds say `type:` themselves
# (integer, number, boolean, string, datetime, json; LeRobot
# features also array and image). Keys of an entry:
#   description  what the value is (required, never empty)
#   unit         physical or counting unit, when there is one
#   allowed      the allowed values or range, when the type does not say it (enums are
#                filled in from the model automatically)
#   derived      how the export computes it, for columns that are not stored as they are
#   private      instead of a description: the reason the column is never exported
#                (secrets, personal data). It is left out of CSV/Parquet and dropped or
#                blanked in the SQLite copy.
#   renamed      the flat tables (CSV, Parquet) carry the column under this other name
# A new database column on an exported table MUST get an entry here, or
# tests/analysis/test_data_dictionary.py fails naming it.
# `{i}` in a column name stands for the object index 0..n_objects-1; a name ending in `*`
# covers every column that begins with what comes before it.

tables:
  studies:
    description: The study and the protocol as run (one row).
    columns:
      id: {description: "Study id (primary key)."}
      name: {description: "The study's name as the experimenter typed it."}
      protocol_name: {description: "Name of the YAML protocol the study runs."}
      protocol_version:
        description: "The protocol's version string, exactly as written in the YAML (text, e.g. '1' or '1.2')."
        allowed: "free text; read it as text, not as a number"
      protocol_snapshot:
        description: "The validated protocol document as run, frozen at creation (JSON object)."
        derived: "canonical JSON of the parsed protocol"
      protocol_sha256: {description: "SHA-256 of the protocol snapshot's canonical JSON.", allowed: "64 hex digits"}
      protocol_source: {description: "The protocol YAML's source text as uploaded."}
      seed: {description: "The study's master random seed (initial-state streams and counterbalancing derive from it)."}
      state_set_version:
        description: "The simulator's initial-state set the study draws from."
        allowed: "singulation-states-v1, -v2, -v3 (studies of different sets are not comparable)"
      created_at: {description: "When the study was created.", unit: "UTC timestamp"}

  participants:
    description: Participants by pseudonymous code; progress and status.
    columns:
      participant_code:
        type: string
        description: "Pseudonymous participant code, unique within the study (e.g. P001)."
        derived: "participants.code"
      id: {description: "Participant id (primary key; the key other tables' participant_id refers to)."}
      study_id: {description: "The study the participant belongs to (studies.id)."}
      code:
        renamed: participant_code
        description: "The pseudonymous code; the CSV and Parquet tables carry it once, as participant_code (like every participant-owned table); the SQLite copy keeps the column."
      enrol_seq: {description: "Order of enrolment within the study (0-based); drives counterbalancing."}
      token_sha256: {private: "hash of the participant's secret link token"}
      status: {description: "Where the participant stands: active, paused, completed, withdrawn or screened_out (a failed check; withdrawn and screened-out data are excluded from the analysis)."}
      phase_index: {description: "Index of the participant's current phase in their flattened phase sequence (0-based)."}
      enrolled_at: {description: "When the participant was enrolled.", unit: "UTC timestamp"}
      completed_at: {description: "When the participant finished the last phase; empty while not finished.", unit: "UTC timestamp"}
      last_activity_at: {description: "Last request or message from the participant; empty before the first.", unit: "UTC timestamp"}

  order_assignments:
    description: Counterbalanced block orders; append-only, the highest seq is current.
    columns:
      participant_code: {type: string, description: "Pseudonymous code of the participant the row belongs to.", derived: "participants.code via participant_id"}
      id: {description: "Row id (primary key)."}
      participant_id: {description: "The participant (participants.id)."}
      seq: {description: "Revision of the participant's order (0 first; an override appends the next)."}
      block_order: {description: "The protocol's block ids in the order this participant does them (JSON list of strings)."}
      order_index: {description: "Index of the order among the protocol's counterbalanced orders; empty for an override that is none of them."}
      source: {description: "How the order was chosen.", allowed: "balanced (the counterbalancer), override (an experimenter)"}
      reason: {description: "The experimenter's stated reason for an override; empty for balanced orders."}
      assigned_at: {description: "When the order was assigned.", unit: "UTC timestamp"}

  phase_progress:
    description: When each participant entered and left each phase.
    columns:
      participant_code: {type: string, description: "Pseudonymous code of the participant the row belongs to.", derived: "participants.code via participant_id"}
      id: {description: "Row id (primary key)."}
      participant_id: {description: "The participant (participants.id)."}
      phase_index: {description: "Position of the phase in the participant's flattened phase sequence (0-based)."}
      phase_id: {description: "The protocol's id of the phase (e.g. hc_block.teleop)."}
      kind: {description: "The phase's kind as the protocol names it (consent, instructions, practice, teleop, label, questionnaire, ...)."}
      block_id: {description: "The counterbalanced block the phase belongs to; empty outside blocks."}
      started_at: {description: "When the participant entered the phase.", unit: "UTC timestamp"}
      completed_at: {description: "When the participant left the phase; empty while in it.", unit: "UTC timestamp"}

  consent_records:
    description: Consent given, with the version and hash of the text shown.
    columns:
      participant_code: {type: string, description: "Pseudonymous code of the participant the row belongs to.", derived: "participants.code via participant_id"}
      id: {description: "Row id (primary key)."}
      participant_id: {description: "The participant (participants.id)."}
      phase_index: {description: "The consent phase's position in the participant's phase sequence."}
      consent_version: {description: "Version of the consent text the participant agreed to."}
      text_sha256: {description: "SHA-256 of the consent text shown.", allowed: "64 hex digits"}
      given_at: {description: "When consent was given.", unit: "UTC timestamp"}

  participant_sessions:
    description: >-
      Browser sessions (no client details). Empty for synthetic participants, who drive the
      study engine directly without a browser.
    columns:
      participant_code: {type: string, description: "Pseudonymous code of the participant the row belongs to.", derived: "participants.code via participant_id"}
      id: {description: "Session id (primary key; trajectories.session_id refers to it)."}
      participant_id: {description: "The participant (participants.id)."}
      active_participant_id: {description: "Equal to participant_id while the session is the participant's active one; empty once ended (enforces one active session)."}
      session_key_sha256: {private: "hash of the browser's secret session key"}
      client_info: {private: "the browser's user agent and screen details (could identify a person)"}
      started_at: {description: "When the browser session began.", unit: "UTC timestamp"}
      last_seen_at: {description: "Last request or message of the session.", unit: "UTC timestamp"}
      ended_at: {description: "When the session ended; empty while active.", unit: "UTC timestamp"}
      end_reason: {description: "Why the session ended; empty while active.", allowed: "replaced (another tab took over), expired, withdrawn, logout, ..."}

  trajectories:
    description: Every trajectory, kept or not; kind, slot/attempt, why it was discarded, success.
    columns:
      participant_code: {type: string, description: "Pseudonymous code of the participant the row belongs to.", derived: "participants.code via participant_id"}
      id: {description: "Trajectory id (primary key; steps and labels refer to it; the LeRobot episodes carry it)."}
      participant_id: {description: "The participant (participants.id)."}
      phase_index: {description: "The phase's position in the participant's phase sequence."}
      phase_id: {description: "The protocol's id of the phase the trajectory was recorded in."}
      kind: {description: "What the trajectory is: hc_demo (teleoperated demonstration), rc_rollout (robot rollout to label), hg_rollout (the robot drove, the participant took over where it went wrong: steps.driver says who drove each step), practice, watching, evaluation or consistency trajectories."}
      conditions: {description: "The learning conditions whose datasets the trajectory feeds (JSON list of 'hc'/'rc'/'hg'; empty for practice, watching and consistency)."}
      iteration: {description: "RC and HG: index k of the policy θ_k that drove the rollout; empty for teleoperated trajectories."}
      slot: {description: "Which demonstration of the phase the trajectory fills (0-based)."}
      attempt: {description: "Retries of the slot before this one (0 = first try)."}
      initial_state: {type: json, description: "The initial scene state (SceneState JSON: step, robot, objects; cm and rad)."}
      initial_state_seed: {description: "Id of the initial state within the study's state set (the stream index it was drawn with)."}
      policy_id: {description: "RC and HG: the policy that drove the rollout (policies.id); empty for teleoperated trajectories."}
      source_trajectory_id: {description: "Relabelling trajectories: the trajectory whose frames are relabelled; empty otherwise."}
      session_id: {description: "The browser session that recorded it (participant_sessions.id); empty for synthetic participants."}
      status: {description: "Recording state: recording (open), complete (reached its end), incomplete (interrupted)."}
      success: {description: "True when some object ended ≥ 10 cm from all others; empty while recording."}
      kept: {description: "True when the trajectory fills its slot and counts as data; false when discarded."}
      accepted: {description: "True once the participant (or the robot phase) accepted the trajectory."}
      discard_reason: {description: "Why a trajectory is not kept; empty when kept.", allowed: "redone, interrupted, abandoned, withdrawn"}
      labelled_at: {description: "RC: when the retroactive labelling was finished; empty otherwise.", unit: "UTC timestamp"}
      started_at: {description: "When recording began.", unit: "UTC timestamp"}
      finished_at: {description: "When recording ended; empty while recording.", unit: "UTC timestamp"}
      paused_seconds: {type: number, description: "How long the trajectory stood still between its start and its end: reloads, dropped connections, another tab taking over, the experimenter's pause (0 when it never did).", unit: "s", derived: "sum of teleop_pauses.seconds of the trajectory"}
      active_seconds: {type: number, description: "The trajectory's own clock: finished_at minus started_at minus paused_seconds, the time the participant spent on it; empty while recording.", unit: "s", derived: "finished_at − started_at − paused_seconds"}

  steps:
    description: >-
      Every step: the scene state before the control, the control executed, the raw input,
      who drove it, server timestamps. Step t's state is the state control t was chosen in.
    columns:
      participant_code: {type: string, description: "Pseudonymous code of the participant the row belongs to.", derived: "participants.code via trajectories"}
      id: {description: "Step id (primary key; labels.step_id refers to it)."}
      trajectory_id: {description: "The trajectory (trajectories.id)."}
      t: {description: "Step index within the trajectory (0-based, contiguous).", unit: "control steps (1 / control_hz s each)"}
      state: {type: json, description: "The exact scene state before the control (SceneState JSON; floats round-trip exactly; replays use it).", unit: "cm, rad"}
      state_step: {type: integer, description: "The state's own step counter (equals t).", derived: "state.step"}
      robot_rotation: {type: number, description: "Arm rotation joint.", unit: "rad", derived: "state.robot.rotation"}
      robot_extension: {type: number, description: "Arm extension joint.", unit: "cm", derived: "state.robot.extension"}
      gripper_x: {type: number, description: "Gripper tip position, x.", unit: "cm (world frame)", derived: "state.robot.gripper_position[0]"}
      gripper_y: {type: number, description: "Gripper tip position, y.", unit: "cm (world frame)", derived: "state.robot.gripper_position[1]"}
      "object_{i}_x": {type: number, description: "Object i's centre of mass, x.", unit: "cm (world frame)", derived: "state.objects[i].position[0]"}
      "object_{i}_y": {type: number, description: "Object i's centre of mass, y.", unit: "cm (world frame)", derived: "state.objects[i].position[1]"}
      "object_{i}_angle": {type: number, description: "Object i's orientation.", unit: "rad", derived: "state.objects[i].angle"}
      control_rotation: {description: "Executed control, rotation, normalised.", unit: "× the protocol's rotation bound per step (1.5° by default)", allowed: "[-1, 1]"}
      control_extension: {description: "Executed control, extension, normalised.", unit: "× the protocol's extension bound per step (1 cm by default)", allowed: "[-1, 1]"}
      raw_input: {description: "The input device's raw reading for human steps (JSON: device, id, mapping, values); empty for robot steps. The database holds it as canonical JSON text (sorted keys, no spaces: the text the step's payload digest hashes); rows stored before 2026-12-15 hold the same value with spaces after separators."}
      driver: {description: "Who chose the executed control (in an hg_rollout the participant's take-overs are human steps, and their control is the participant's command, the label HG-DAgger trains on).", allowed: "human, robot"}
      client_time: {description: "The browser's clock when the command was sent; empty for robot steps.", unit: "ms (performance.now)"}
      server_time: {description: "When the server simulated the step.", unit: "UTC timestamp"}
      client_frame_t: {description: "The frame the browser was showing when it sent the command (the t of that frame); empty for robot steps and rows stored before timing was recorded.", unit: "control steps"}
      server_received_at: {description: "When the server received the command of a human step; empty for robot steps.", unit: "UTC timestamp"}
      server_step_ms: {description: "Server time from receiving the command to sending the next frame (simulation and queueing for the store).", unit: "ms"}
      server_sent_at: {description: "When the server sent the frame the step led to.", unit: "UTC timestamp"}
      round_trip_ms: {description: "The round trip that delivered the frame this step's command was chosen on (command t−1 sent → frame t received, matched by the echoed step number), as the browser measured it; empty for the first step of a (resumed) episode and for synthetic participants.", unit: "ms (browser clock)"}
      frame_displayed_ms: {description: "When the browser showed the frame this step's command was chosen on (handed to the canvas, drawn on the next animation frame).", unit: "ms (performance.now, the browser's clock of client_time)"}
      recorded_at: {description: "When the step was committed to the store.", unit: "UTC timestamp"}
      payload_sha256: {description: "SHA-256 of the stored payload; answers resends idempotently.", allowed: "64 hex digits"}

  teleop_pauses:
    description: >-
      Each time a teleoperated demonstration stood still and went on (a reload, a dropped
      connection, another tab taking over, the experimenter's pause): the page waited for
      the participant's Continue. The demonstration's own clock excludes these.
    columns:
      participant_code: {type: string, description: "Pseudonymous code of the participant the row belongs to.", derived: "participants.code via trajectories"}
      id: {description: "Pause id (primary key)."}
      trajectory_id: {description: "The demonstration (trajectories.id)."}
      t: {description: "The step the demonstration went on at (steps.t of the first step after it).", unit: "control steps"}
      paused_at: {description: "When the last step before the pause was executed.", unit: "UTC timestamp"}
      resumed_at: {description: "When step t was commanded after Continue.", unit: "UTC timestamp"}
      seconds: {description: "resumed_at minus paused_at.", unit: "s"}

  labels:
    description: Retroactive labels; every revision (edits append; the highest revision is current).
    columns:
      participant_code: {type: string, description: "Pseudonymous code of the participant the row belongs to.", derived: "participants.code via trajectories"}
      id: {description: "Label row id (primary key)."}
      trajectory_id: {description: "The labelled trajectory (trajectories.id)."}
      step_id: {description: "The labelled step (steps.id)."}
      t: {description: "Index of the labelled step within its trajectory (its state is steps.state at that t)."}
      revision: {description: "Label revision; 1 is the first label, each edit adds one (edit count = max - 1)."}
      rotation: {description: "Label: the rotation the participant says should have been executed, normalised.", allowed: "[-1, 1]", unit: "× rotation bound"}
      extension: {description: "Label: the extension the participant says should have been executed, normalised.", allowed: "[-1, 1]", unit: "× extension bound"}
      client_time: {description: "The browser's clock when the label was given.", unit: "ms (performance.now)"}
      frame_delay_ms: {description: "How long after its frame was shown the label was given (browser-measured); empty for labels stored before timing was recorded.", unit: "ms"}
      given_at: {description: "When the label was stored.", unit: "UTC timestamp"}
      payload_sha256: {description: "SHA-256 of the stored payload; answers resends idempotently.", allowed: "64 hex digits"}

  questionnaire_answers:
    description: Questionnaire answers, one row per item.
    columns:
      participant_code: {type: string, description: "Pseudonymous code of the participant the row belongs to.", derived: "participants.code via participant_id"}
      id: {description: "Row id (primary key)."}
      participant_id: {description: "The participant (participants.id)."}
      phase_index: {description: "The questionnaire phase's position in the participant's phase sequence."}
      phase_id: {description: "The protocol's id of the questionnaire phase."}
      questionnaire: {description: "Which questionnaire (e.g. nasa_tlx, preference)."}
      block_id: {description: "The block the questionnaire follows; empty for end-of-study questionnaires."}
      item_id: {description: "The item within the questionnaire."}
      value: {description: "Numeric answer (scale items); empty for free-text items.", allowed: "the item's scale as the protocol states it"}
      text_value: {description: "Free-text or choice answer; empty for numeric items."}
      answered_at: {description: "When the answer was stored.", unit: "UTC timestamp"}

  check_results:
    description: >-
      Attempts at check phases: the comprehension quiz (answers and wrong questions) and the
      device check before the first demonstration (window, round trip, canvas, problems).
    columns:
      participant_code: {type: string, description: "Pseudonymous code of the participant the row belongs to.", derived: "participants.code via participant_id"}
      id: {description: "Check result id (primary key)."}
      participant_id: {description: "The participant (participants.id)."}
      phase_index: {description: "The phase's position in the participant's phase sequence (the quiz, or the phase the device check ran in)."}
      phase_id: {description: "The protocol's id of that phase."}
      kind: {description: "Which check.", allowed: "quiz, device"}
      attempt: {description: "Attempt number at this phase (0-based); a quiz screens out after the protocol's max_attempts failures."}
      passed: {description: "1 when the attempt passed (every quiz answer right; every device threshold met)."}
      details: {type: json, description: "Quiz: answers (question id → option index) and wrong (question ids). Device: width, height (CSS px), rtt_ms (median round trip), canvas_ok, input_device, problems (the messages shown)."}
      at: {description: "When the attempt was stored.", unit: "UTC timestamp"}

  interaction_events:
    description: >-
      The interaction log: the tab hidden or shown again, the window losing or regaining
      focus, fullscreen entered or left, each with the phase and the trajectory on screen.
    columns:
      participant_code: {type: string, description: "Pseudonymous code of the participant the row belongs to.", derived: "participants.code via participant_id"}
      id: {description: "Event id (primary key)."}
      participant_id: {description: "The participant (participants.id)."}
      client_id: {description: "Random id of the browser page that sent the event (a resent batch carries the same id and seq and is stored once)."}
      seq: {description: "The event's number within its page (0-based)."}
      event: {description: "What happened.", allowed: "hidden, visible, blur, focus, fullscreen_enter, fullscreen_exit, pagehide"}
      phase_index: {description: "The phase the page was showing (position in the participant's phase sequence)."}
      phase_id: {description: "The protocol's id of that phase."}
      trajectory_id: {description: "The trajectory on screen when it happened (trajectories.id); empty outside an episode. A trajectory with a hidden event is flagged on the dashboard."}
      client_time: {description: "The browser's clock when it happened.", unit: "ms since the Unix epoch (client clock)"}
      received_at: {description: "When the server stored the event.", unit: "UTC timestamp"}

  policies:
    description: Trained policies, one per participant, condition and number of demonstrations.
    columns:
      participant_code: {type: string, description: "Pseudonymous code of the participant the row belongs to.", derived: "participants.code via participant_id"}
      id: {description: "Policy id (primary key)."}
      participant_id: {description: "The participant whose data trained it (participants.id)."}
      condition: {description: "Learning condition.", allowed: "hc, rc, hg"}
      iteration: {description: "Index of the policy among its condition's training points (RC: θ_k)."}
      n_demos: {description: "Number of demonstrations (kept trajectories) in the training set.", unit: "trajectories"}
      dataset_sha256: {description: "SHA-256 of the training set (trajectory ids and their data); equal hashes = same data."}
      trajectory_ids: {description: "The trajectories it was trained on (JSON list of trajectories.id)."}
      preset: {description: "The learner's preset (e.g. fast, paper, feature_ridge)."}
      weights_path: {description: "Only for policies trained before weights were stored in the database (migration 0400) whose file was on another host: where it lies on the server that trained it; empty otherwise."}
      weights_sha256: {description: "SHA-256 of the weights file."}
      training_metrics: {description: "Training metrics (JSON: losses, epochs, timing)."}
      code_version: {description: "The lfd-study version (and git revision) that trained it."}
      job_id: {description: "The training job (jobs.id)."}
      created_at: {description: "When the policy was stored.", unit: "UTC timestamp"}

  evaluations:
    description: Each policy on each held-out initial state.
    columns:
      participant_code: {type: string, description: "Pseudonymous code of the participant the row belongs to.", derived: "participants.code via policies"}
      id: {description: "Row id (primary key)."}
      policy_id: {description: "The evaluated policy (policies.id)."}
      evaluation_set: {description: "The held-out state set (e.g. held_out_30)."}
      state_index: {description: "Index of the initial state within the evaluation set."}
      success: {description: "True when the policy singulated an object from that state within the horizon."}
      steps: {description: "Steps the evaluation rollout took.", unit: "control steps"}
      job_id: {description: "The evaluation job (jobs.id)."}
      created_at: {description: "When the evaluation was stored.", unit: "UTC timestamp"}

  jobs:
    description: Training and evaluation jobs.
    columns:
      participant_code: {type: string, description: "Pseudonymous code of the participant the job is for.", derived: "participants.code via participant_id"}
      id: {description: "Job id (primary key)."}
      kind: {description: "What the job does.", allowed: "train_policy, evaluate_policy"}
      status: {description: "Queue state.", allowed: "queued, running, done, failed"}
      dedupe_key: {description: "Natural key: duplicate requests for the same work share one job."}
      study_id: {description: "The study (studies.id)."}
      participant_id: {description: "The participant (participants.id)."}
      payload: {description: "The job's parameters (JSON)."}
      priority: {description: "Queue priority; lower runs first."}
      attempts: {description: "How many times a worker claimed the job."}
      max_attempts: {description: "Claims allowed before the job fails for good (the protocol's settings.jobs.max_attempts)."}
      retry_backoff_s: {description: "Base back-off before a retry; the n-th retry waits this times 2^(n-1), at most 600 s (the protocol's settings.jobs.backoff_s).", unit: "s"}
      not_before: {description: "A queued retry is not claimed before this; empty when it may run at once.", unit: "UTC timestamp"}
      lease_owner: {description: "The worker holding the job's lease; empty when none."}
      lease_expires_at: {description: "When the current lease runs out.", unit: "UTC timestamp"}
      heartbeat_at: {description: "The worker's last heartbeat.", unit: "UTC timestamp"}
      progress: {description: "The worker's last progress report (JSON)."}
      result: {description: "The job's result (JSON: policy id or evaluation summary)."}
      error: {description: "The last error message of a failed attempt; empty otherwise."}
      created_at: {description: "When the job was queued.", unit: "UTC timestamp"}
      started_at: {description: "When a worker first claimed it.", unit: "UTC timestamp"}
      finished_at: {description: "When it finished (done or failed).", unit: "UTC timestamp"}

  audit_events:
    description: The append-only audit log of this study.
    columns:
      id: {description: "Event id (primary key, increasing in time)."}
      at: {description: "When the event happened.", unit: "UTC timestamp"}
      actor: {description: "Who acted: participant:<code>, admin:<account>, worker:<id> or system."}
      action: {description: "What happened (dotted name, e.g. enrol, trajectory.keep, export.csv)."}
      study_id: {description: "The study concerned."}
      participant_id: {description: "The participant concerned (participants.id); empty when none."}
      details: {description: "The event's details (JSON object)."}

  results:
    description: Success per participant, condition and number of demos (derived from evaluations).
    columns:
      participant_code: {type: string, description: "Pseudonymous participant code."}
      policy_id: {type: integer, description: "The policy evaluated (policies.id)."}
      condition: {type: string, description: "Learning condition.", allowed: "hc, rc, hg"}
      n_demos: {type: integer, description: "Demonstrations the policy was trained on.", unit: "trajectories"}
      successes: {type: integer, description: "Held-out states singulated.", unit: "states", derived: "sum of evaluations.success"}
      n_states: {type: integer, description: "Held-out states evaluated.", unit: "states", derived: "count of evaluations"}
      success_rate: {type: number, description: "Share of held-out states singulated.", allowed: "[0, 1]", derived: "successes / n_states"}

  lerobot_frames:
    description: >-
      LeRobot v3 dataset, data/chunk-*/file-*.parquet: one row per stored step of a kept
      trajectory.
    columns:
      observation.state:
        type: array
        description: "float32 vector: robot_rotation (rad), robot_extension (cm), gripper_x, gripper_y (cm), then object_{i}_x, object_{i}_y (cm), object_{i}_angle (rad) for each object; names in meta/info.json."
        derived: "steps.state"
      observation.image: {type: image, description: "The policy's binary overhead view (uint8 PNG, H×W×1, values 0/255) re-rendered from the stored exact state.", derived: "sim.render.render_policy_view(steps.state)"}
      observation.images.top: {type: image, description: "Optional (--color): the colour view of the stored state (PNG, H×W×3).", derived: "sim.render.render_color(steps.state)"}
      action: {type: array, description: "float32 (rotation, extension), normalised [-1, 1]: the executed command for HC demonstrations and HG rollouts, the current label for RC rollouts (the executed control where unlabelled, see label_mask).", derived: "steps.control_* or labels (highest revision)"}
      action.executed: {type: array, description: "float32 (rotation, extension): the control the robot executed in this frame.", derived: "steps.control_rotation, steps.control_extension"}
      label_mask: {type: boolean, description: "True when `action` is supervision: every HC frame, an RC frame's label, an HG (intervention) frame the human drove; false for an unlabelled RC frame or a robot-driven HG frame."}
      driver_human: {type: boolean, description: "True when a human chose the executed control, false when the robot did.", derived: "steps.driver == human"}
      timestamp: {type: number, description: "Time of the frame within its episode.", unit: "s", derived: "frame_index / fps"}
      frame_index: {type: integer, description: "Frame within the episode (= steps.t)."}
      episode_index: {type: integer, description: "The episode (0-based, in trajectory id order)."}
      index: {type: integer, description: "Frame index over the whole dataset."}
      task_index: {type: integer, description: "The task (meta/tasks.parquet)."}

  lerobot_episodes:
    description: LeRobot v3 dataset, meta/episodes/chunk-*/file-*.parquet, one row per episode.
    columns:
      episode_index: {type: integer, description: "The episode (0-based)."}
      tasks: {type: array, description: "The episode's task texts (list of strings)."}
      length: {type: integer, description: "Frames in the episode.", unit: "frames"}
      data/chunk_index: {type: integer, description: "Chunk of the data file holding the episode's frames."}
      data/file_index: {type: integer, description: "File within the chunk holding the episode's frames."}
      dataset_from_index: {type: integer, description: "First frame's global index."}
      dataset_to_index: {type: integer, description: "One past the last frame's global index."}
      meta/episodes/chunk_index: {type: integer, description: "Chunk of this episodes file."}
      meta/episodes/file_index: {type: integer, description: "File within the chunk of this episodes file."}
      trajectory_id: {type: integer, description: "The stored trajectory (trajectories.id); `lfd-study replay --trajectory N` re-simulates it."}
      participant_code: {type: string, description: "Pseudonymous participant code."}
      condition: {type: string, description: "The learning condition(s) the trajectory feeds (hc, rc, hg, or hc+rc(+hg) for shared demonstrations).", derived: "trajectories.conditions joined with +"}
      kind: {type: string, description: "hc_demo, rc_rollout or hg_rollout (intervention).", derived: "trajectories.kind"}
      phase_id: {type: string, description: "The protocol's phase id."}
      slot: {type: integer, description: "Demonstration slot within the phase (0-based)."}
      attempt: {type: integer, description: "Retries of the slot before this one."}
      iteration: {type: integer, description: "RC: index k of the policy that drove the rollout; -1 for HC."}
      success: {type: boolean, description: "True when the trajectory singulated an object."}
      initial_state_id: {type: integer, description: "Id of the initial state within the state set.", derived: "trajectories.initial_state_seed"}
      state_set_version: {type: string, description: "The study's initial-state set.", derived: "studies.state_set_version"}
      "stats/*": {type: array, description: "The episode's own statistics of one feature, stats/<feature>/<stat> (min, max, mean, std, count, q01..q99), as meta/stats.json has them for the whole dataset."}
