-- hexlink.lua -- ArduPilot bridge: hexlink's SET_ACTUATOR_CONTROL_TARGET -> Motor1..Motor6 PWM.
--
-- Copy to the SD card's APM/scripts/ (SITL: scripts/ of the working directory), set SCR_ENABLE 1
-- and reboot. docs/autopilots.md has the whole chain; fc/ardupilot/hexlink-sitl.parm the
-- parameters.
--
-- What it does, every run (about every 1 ms, ~210 runs/s measured on SITL):
--   * drains every queued SET_ACTUATOR_CONTROL_TARGET (id 139) frame, and the daemon's mirrored
--     GUIDED target (SET_POSITION_TARGET_LOCAL_NED, id 84, which ArduPilot itself also acts on);
--   * keeps only frames from HXL_SYSID/HXL_COMPID addressed to this vehicle (target_system =
--     MAV_SYSID / SYSID_THISMAV, target_component 1 or 0) with group_mlx 0 and six finite controls;
--   * passes -- writes controls[0..5] in [0, 1] (clamped) to the outputs whose SERVOn_FUNCTION is
--     Motor1..Motor6 (33..38) as PWM between MOT_PWM_MIN and MOT_PWM_MAX, with an override that
--     expires after HXL_TIMEOUT_MS -- only while ArduPilot is armed AND in the flight mode
--     hexlink flies in (HXL_MODE, GUIDED by default) AND frames arrive;
--   * takes the motors back for ArduPilot's own controller (the overrides released within one
--     of its loops) on each of these triggers, and tells the ground station why:
--       - frames stop for HXL_TIMEOUT_MS (daemon killed or stalled): HXL_ACTION;
--       - the pilot (RC) or a ground station leaves HXL_MODE: at once, the new mode flies;
--       - the envelope the bridge checks itself: tilt beyond HXL_TILT_DEG, distance from the
--         mirrored target beyond HXL_DIST_M (0: off), or more than HXL_BAD_N frames in a row
--         with a non-finite or out-of-range control: HXL_ACTION;
--   * HXL_ACTION: 0 none (outputs fall back; passing resumes when frames return),
--     1 disarm, 2 LAND at once, 3 hold then land (default): BRAKE -- ArduCopter's position
--     hold that needs no pilot input and ignores GUIDED targets -- for HXL_HOLD_S, then LAND;
--     HXL_HOLD_S 0 lands at once. 2 and 3 disarm instead when ArduPilot does not think it is
--     flying (on the ground), or when LAND is refused;
--   * hand-back: back in HXL_MODE (the pilot's switch), armed, frames arriving and none of the
--     envelope's checks failing, it passes again. The daemon is told on every change:
--     NAMED_VALUE_FLOAT HXL_PASS 1 (passing) / 0 (ArduPilot flies), at once, so it can start its
--     controllers from the current state before its frames reach the motors again;
--   * while passing, every THX_MS, tells the daemon how far the own throttle of ArduPilot -- what its
--     controller would command, reaching no motor -- is above its hover throttle: NAMED_VALUE_FLOAT
--     HXL_THX = motors:get_throttle() - MOT_THST_HOVER. The daemon moves its mirrored GUIDED
--     target a little until that is ~0, so a take-over starts with the throttle of a hover;
--   * while passing on the 6DoF frame (FRAME_CLASS 16), keeps ArduPilot's attitude target at the
--     vehicle's roll and pitch, low-passed over OFFSET_TAU_MS (attitude_control:
--     set_offset_roll_pitch), and sets it back to level when ArduPilot takes over: in a tilted
--     hover ArduPilot's own controller -- running, reaching no motor -- otherwise saw a 10 deg
--     attitude error, its rate integrators wound up in the shadow, and a take-over from there
--     swung the vehicle to 30 deg (measured). Low-passed, because a sustained tilt is what winds
--     it up, and a fault's fast swing must not carry ArduPilot's target along with it;
--   * tells the ground station (STATUSTEXT) when it starts passing, when and why it stops, and
--     when it rejects a frame (at most one text per reason per 5 s), and once a second while
--     frames arrive sends NAMED_VALUE_FLOAT HXL_FPS (accepted frames/s) and HXL_RUNS (runs/s).
--
-- Facts this relies on (checked on ArduCopter 4.7 SITL):
--   * mavlink:receive_chan() returns ArduPilot's mavlink_message_t, not the wire frame:
--     checksum u16, magic, len, incompat, compat, seq, sysid, compid u8, msgid u24, then the
--     payload from byte 13 (1-based 13), MAVLink 2 zero-trimmed to `len` bytes.
--   * Every sender on every port reaches the script: the sender filter is ours.
--   * ArduPilot applies PWM overrides even disarmed: arming:is_armed() is the only interlock.
--   * Lua integers are 32-bit: the uint64 time_usec is skipped, never unpacked.

local MSG_ID = 139              -- SET_ACTUATOR_CONTROL_TARGET
local TARGET_MSG_ID = 84        -- SET_POSITION_TARGET_LOCAL_NED (the mirrored GUIDED target)
local PAYLOAD_LEN = 43          -- time_usec u64, controls f32[8], group_mlx, target_system, target_component
local TARGET_PAYLOAD_LEN = 53   -- time_boot_ms u32, x..yaw_rate f32[11], type_mask u16, target sys/comp, frame
local CONTROLS_OFFSET = 9       -- 1-based offset of controls[0] in the payload (after time_usec)
local HEADER_LEN = 12           -- mavlink_message_t bytes before the payload
local N_MOTORS = 6
local MOTOR1_FUNCTION = 33      -- SERVOn_FUNCTION of Motor1; Motor6 is 38
local QUEUE_LEN = 25            -- mavlink:init clamps the queue to 25 frames
local RUN_MS = 1                -- reschedule; the scheduler makes it ~5 ms (~210 runs/s)
local IDLE_RUN_MS = 100         -- while HXL_ENABLE = 0
local CONFIG_MS = 1000          -- re-read parameters and the channel map this often
local REJECT_TEXT_MS = 5000     -- at most one rejection text per reason per this many ms
local TEXT_MAX = 50             -- STATUSTEXT carries 50 characters; longer ones arrive split
local STATS_MS = 1000
local THX_MS = 100              -- HXL_THX this often while passing
local RELEASE_MS = 1            -- an override this short ends after one ArduPilot loop
local TARGET_FRESH_MS = 1000    -- the distance check uses a mirrored target at most this old
local RANGE_TOL = 1e-3          -- a control outside [-tol, 1 + tol] is out of range
local MAV_FRAME_LOCAL_NED = 1
local POS_IGNORE = 7            -- type_mask bits 1, 2, 4: x, y, z ignored

local MAV_SEVERITY_CRITICAL = 2
local MAV_SEVERITY_WARNING = 4
local MAV_SEVERITY_INFO = 6
local MODE_GUIDED = 4           -- ArduCopter flight modes
local MODE_LAND = 9
local MODE_BRAKE = 17
local FRAME_CLASS_6DOF = 16     -- the 6DoF scripting frame: attitude_control takes roll/pitch offsets
local OFFSET_TAU_MS = 500       -- the attitude offset follows the vehicle's roll/pitch this slowly

local ACTION_NONE, ACTION_DISARM, ACTION_LAND, ACTION_HOLD = 0, 1, 2, 3

-- own parameters: table key 87, prefix HXL_
local PARAM_KEY = 87
local PARAM_PREFIX = "HXL_"
assert(param:add_table(PARAM_KEY, PARAM_PREFIX, 10), "hexlink: could not add param table 87 (key taken?)")
assert(param:add_param(PARAM_KEY, 1, "ENABLE", 1), "hexlink: could not add HXL_ENABLE")
assert(param:add_param(PARAM_KEY, 2, "TIMEOUT_MS", 100), "hexlink: could not add HXL_TIMEOUT_MS")
assert(param:add_param(PARAM_KEY, 3, "SYSID", 1), "hexlink: could not add HXL_SYSID")
assert(param:add_param(PARAM_KEY, 4, "COMPID", 191), "hexlink: could not add HXL_COMPID")
assert(param:add_param(PARAM_KEY, 5, "ACTION", ACTION_HOLD), "hexlink: could not add HXL_ACTION")
assert(param:add_param(PARAM_KEY, 6, "MODE", MODE_GUIDED), "hexlink: could not add HXL_MODE")
assert(param:add_param(PARAM_KEY, 7, "HOLD_S", 10), "hexlink: could not add HXL_HOLD_S")
assert(param:add_param(PARAM_KEY, 8, "TILT_DEG", 40), "hexlink: could not add HXL_TILT_DEG")
assert(param:add_param(PARAM_KEY, 9, "DIST_M", 2), "hexlink: could not add HXL_DIST_M")
assert(param:add_param(PARAM_KEY, 10, "BAD_N", 5), "hexlink: could not add HXL_BAD_N")

mavlink:init(QUEUE_LEN, 2)
mavlink:register_rx_msgid(MSG_ID)
mavlink:register_rx_msgid(TARGET_MSG_ID)

local function now_ms()
  return millis():toint()
end

-- elapsed ms from `since` to `now`, right across the 32-bit wrap of millis()
local function elapsed_ms(now, since)
  return (now - since) & 0xFFFFFFFF
end

local function text(severity, msg)
  gcs:send_text(severity, string.sub("hexlink: " .. msg, 1, TEXT_MAX))
end

local function param_or(name, default)
  local v = param:get(name)
  if v == nil then
    return default
  end
  return v
end

-- configuration, refreshed every CONFIG_MS
local cfg = {
  enable = 0, timeout_ms = 100, sysid = 1, compid = 191, action = ACTION_HOLD, mode = MODE_GUIDED,
  hold_ms = 10000, tilt_rad = math.rad(40), dist_m = 2, bad_n = 5,
  own_sysid = 1, pwm_min = 1000, pwm_max = 2000, chans = nil, problem = nil,
}
local cfg_at = nil

local function read_config(now)
  cfg.enable = param_or("HXL_ENABLE", 0)
  cfg.timeout_ms = math.floor(math.max(20, math.min(2000, param_or("HXL_TIMEOUT_MS", 100))))
  cfg.sysid = math.floor(param_or("HXL_SYSID", 1))
  cfg.compid = math.floor(param_or("HXL_COMPID", 191))
  cfg.action = math.floor(param_or("HXL_ACTION", ACTION_HOLD))
  cfg.mode = math.floor(param_or("HXL_MODE", MODE_GUIDED))
  cfg.hold_ms = math.floor(1000 * math.max(0, math.min(600, param_or("HXL_HOLD_S", 10))))
  cfg.tilt_rad = math.rad(math.max(5, math.min(90, param_or("HXL_TILT_DEG", 40))))
  cfg.dist_m = math.max(0, param_or("HXL_DIST_M", 2))
  cfg.bad_n = math.floor(math.max(1, math.min(100, param_or("HXL_BAD_N", 5))))
  -- MAV_SYSID since ArduPilot 4.7, SYSID_THISMAV before
  cfg.own_sysid = math.floor(param:get("MAV_SYSID") or param_or("SYSID_THISMAV", 1))
  cfg.pwm_min = param_or("MOT_PWM_MIN", 0)
  cfg.pwm_max = param_or("MOT_PWM_MAX", 0)
  cfg.hover = param:get("MOT_THST_HOVER")  -- nil: no HXL_THX
  cfg.six_dof = param:get("FRAME_CLASS") == FRAME_CLASS_6DOF
  cfg.problem = nil
  if not (cfg.pwm_min >= 800 and cfg.pwm_max <= 2200 and cfg.pwm_min < cfg.pwm_max) then
    cfg.problem = string.format("MOT_PWM_MIN/MAX %d/%d bad",
      math.floor(cfg.pwm_min), math.floor(cfg.pwm_max))
  end
  local chans = {}
  for i = 1, N_MOTORS do
    local chan = SRV_Channels:find_channel(MOTOR1_FUNCTION + i - 1)
    if chan == nil then
      cfg.problem = cfg.problem or string.format("no output is Motor%d (%d)", i, MOTOR1_FUNCTION + i - 1)
    end
    chans[i] = chan
  end
  cfg.chans = chans
  cfg_at = now
end

-- state
local passing = false       -- overrides being written
local last_frame_at = nil   -- millis of the newest accepted frame
local last_pwm = {}         -- the PWM last written per motor (released with it)
local bad_run = 0           -- frames in a row with a non-finite or out-of-range control
local target = nil          -- the newest mirrored target {n, e, d} (m, EKF origin NED)
local target_at = nil
local hold_since = nil      -- millis at which our BRAKE hold began (LAND after HXL_HOLD_S)
local reject_text_at = {}   -- reason -> millis of its last text
local rejects_since_text = {}
local problem_said = nil
local stats_at = nil
local thx_at = nil          -- millis of the last HXL_THX
local offset_roll, offset_pitch, offset_at = 0.0, 0.0, nil  -- the attitude offset (deg), its last update
local frames_in_window, runs_in_window = 0, 0

-- a rejected frame: one text per reason per REJECT_TEXT_MS, "+N" = frames since the last text
local function reject(now, reason, sysid, compid, detail)
  local n = (rejects_since_text[reason] or 0) + 1
  rejects_since_text[reason] = n
  local last = reject_text_at[reason]
  if last == nil or elapsed_ms(now, last) >= REJECT_TEXT_MS then
    local more = ""
    if n > 1 then
      more = string.format(" +%d", n - 1)
    end
    text(MAV_SEVERITY_WARNING, string.format("ignored %d/%d: %s%s", sysid, compid, detail, more))
    reject_text_at[reason] = now
    rejects_since_text[reason] = 0
  end
end

local function is_finite(x)
  return x == x and x ~= math.huge and x ~= -math.huge
end

-- the payload of a queued message, zero-padded to `full` bytes (MAVLink 2 trims trailing zeros)
local function payload_of(msg, len, full)
  local n = math.min(len, full, #msg - HEADER_LEN)
  return string.sub(msg, HEADER_LEN + 1, HEADER_LEN + n) .. string.rep("\0", full - n)
end

-- a mirrored target from the daemon: remember its position (ArduPilot acts on the message itself)
local function take_target(now, msg, len)
  local payload = payload_of(msg, len, TARGET_PAYLOAD_LEN)
  -- time_boot_ms (bytes 1..4) is skipped
  local x, y, z, _, _, _, _, _, _, _, _, mask, tsys, _, frame = string.unpack("<fffffffffffHBBB", payload, 5)
  if tsys == cfg.own_sysid and frame == MAV_FRAME_LOCAL_NED and (mask & POS_IGNORE) == 0
      and is_finite(x) and is_finite(y) and is_finite(z) then
    target, target_at = { x, y, z }, now
  end
end

-- decode one queued message; returns controls[1..6] (and whether one is out of range), or nil
local function decode(now, msg)
  if msg == nil or #msg < HEADER_LEN then
    return nil
  end
  local _, magic, len, _, _, _, sysid, compid, msgid = string.unpack("<HBBBBBBBI3", msg, 1)
  if (msgid ~= MSG_ID and msgid ~= TARGET_MSG_ID) or (magic ~= 0xFD and magic ~= 0xFE) then
    return nil
  end
  if sysid ~= cfg.sysid or compid ~= cfg.compid then
    if msgid == MSG_ID then
      reject(now, "sender", sysid, compid, "not HXL_SYSID/COMPID")
    end
    return nil
  end
  if msgid == TARGET_MSG_ID then
    take_target(now, msg, len)
    return nil
  end
  -- payload: exactly `len` bytes (the struct may carry more), zero-padded back to full length
  local payload = payload_of(msg, len, PAYLOAD_LEN)
  -- time_usec (bytes 1..8) is skipped: 32-bit Lua integers cannot hold it
  local c1, c2, c3, c4, c5, c6, _, _, group, tsys, tcomp =
    string.unpack("<ffffffffBBB", payload, CONTROLS_OFFSET)
  if tsys ~= cfg.own_sysid or (tcomp ~= 1 and tcomp ~= 0) then
    reject(now, "target", sysid, compid, string.format("target %d/%d", tsys, tcomp))
    return nil
  end
  if group ~= 0 then
    reject(now, "group", sysid, compid, string.format("group %d", group))
    return nil
  end
  local controls = { c1, c2, c3, c4, c5, c6 }
  local out_of_range = false
  for i = 1, N_MOTORS do
    -- a non-finite control means the sender is broken: drop the whole frame (a half-applied
    -- frame would tip the vehicle); the last good outputs hold until HXL_TIMEOUT_MS. NaN never
    -- reaches an output. HXL_BAD_N such frames in a row (or out-of-range ones) end passing.
    if not is_finite(controls[i]) then
      reject(now, "finite", sysid, compid, string.format("control %d not finite", i - 1))
      bad_run = bad_run + 1
      return nil
    end
    if controls[i] < -RANGE_TOL or controls[i] > 1 + RANGE_TOL then
      out_of_range = true
    end
  end
  if out_of_range then
    bad_run = bad_run + 1
  else
    bad_run = 0
  end
  return controls
end

local function write_outputs(controls)
  local span = cfg.pwm_max - cfg.pwm_min
  for i = 1, N_MOTORS do
    local u = math.max(0.0, math.min(1.0, controls[i]))
    local pwm = math.floor(cfg.pwm_min + u * span + 0.5)
    last_pwm[i] = pwm
    SRV_Channels:set_output_pwm_chan_timeout(cfg.chans[i], pwm, cfg.timeout_ms)
  end
end

-- ArduPilot's attitude target offset (6DoF frame only): the vehicle's roll and pitch while
-- passing, low-passed, so its shadow controller sees no lasting attitude error; level again when
-- it takes over (its input shaping then levels the vehicle at its own rates)
local function offset_attitude(roll_deg, pitch_deg)
  if cfg.six_dof then
    attitude_control:set_offset_roll_pitch(roll_deg, pitch_deg)
  end
end

local function follow_attitude(now)
  local k = 0.0
  if offset_at ~= nil then
    k = math.min(1.0, elapsed_ms(now, offset_at) / OFFSET_TAU_MS)
  end
  offset_roll = offset_roll + k * (math.deg(ahrs:get_roll_rad()) - offset_roll)
  offset_pitch = offset_pitch + k * (math.deg(ahrs:get_pitch_rad()) - offset_pitch)
  offset_at = now
  offset_attitude(offset_roll, offset_pitch)
end

-- stop passing: the overrides end after one ArduPilot loop (not HXL_TIMEOUT_MS later), with
-- the last PWM (armed: no step in that loop) or MOT_PWM_MIN (disarmed: an override applies
-- even disarmed, so none lingers); the daemon is told at once
local function stop_passing(disarmed)
  passing = false
  for i = 1, N_MOTORS do
    if cfg.chans[i] ~= nil and last_pwm[i] ~= nil then
      local pwm = last_pwm[i]
      if disarmed then
        pwm = math.floor(cfg.pwm_min)
      end
      SRV_Channels:set_output_pwm_chan_timeout(cfg.chans[i], pwm, RELEASE_MS)
    end
  end
  offset_roll, offset_pitch, offset_at = 0.0, 0.0, nil
  offset_attitude(0, 0)
  gcs:send_named_float("HXL_PASS", 0)
end

local function land_or_disarm(why)
  if vehicle:set_mode(MODE_LAND) then
    text(MAV_SEVERITY_CRITICAL, why .. ": LAND")
  else
    text(MAV_SEVERITY_CRITICAL, why .. ": LAND failed, disarm")
    arming:disarm()
  end
end

-- ArduPilot takes the motors: what HXL_ACTION says, `why` in every text
local function take_over(now, why)
  local disarm = cfg.action == ACTION_DISARM or (cfg.action ~= ACTION_NONE and not vehicle:get_likely_flying())
  stop_passing(disarm)
  if cfg.action == ACTION_NONE then
    text(MAV_SEVERITY_CRITICAL, why .. ": outputs to ArduPilot")
  elseif disarm then
    text(MAV_SEVERITY_CRITICAL, why .. ": disarming")
    arming:disarm()
  elseif cfg.action == ACTION_HOLD and cfg.hold_ms > 0 then
    if vehicle:set_mode(MODE_BRAKE) then
      hold_since = now
      text(MAV_SEVERITY_CRITICAL, string.format("%s: hold %d s", why, cfg.hold_ms // 1000))
    else
      land_or_disarm(why .. ", BRAKE failed")
    end
  else
    land_or_disarm(why)
  end
end

-- the envelope the bridge checks itself while passing; nil when inside, else why not
local function envelope(now)
  if bad_run > cfg.bad_n then
    return string.format("%d bad frames", bad_run)
  end
  local roll, pitch = ahrs:get_roll_rad(), ahrs:get_pitch_rad()
  local c = math.cos(roll) * math.cos(pitch)
  local tilt = math.acos(math.max(-1, math.min(1, c)))
  if tilt > cfg.tilt_rad then
    return string.format("tilt %d deg", math.floor(math.deg(tilt) + 0.5))
  end
  if cfg.dist_m > 0 and target ~= nil and elapsed_ms(now, target_at) <= TARGET_FRESH_MS then
    local pos = ahrs:get_relative_position_NED_origin()
    if pos ~= nil then
      local dn, de, dd = pos:x() - target[1], pos:y() - target[2], pos:z() - target[3]
      local d = math.sqrt(dn * dn + de * de + dd * dd)
      if d > cfg.dist_m then
        return string.format("%.1f m off target", d)
      end
    end
  end
  return nil
end

local function update()
  local now = now_ms()
  if cfg_at == nil or elapsed_ms(now, cfg_at) >= CONFIG_MS then
    read_config(now)
  end

  if cfg.enable == 0 then
    -- disabled: drop whatever is queued so nothing stale is applied when re-enabled
    while mavlink:receive_chan() do end
    if passing then
      stop_passing(not arming:is_armed())
    end
    last_frame_at, hold_since, bad_run = nil, nil, 0
    return update, IDLE_RUN_MS
  end

  runs_in_window = runs_in_window + 1
  local newest = nil
  while true do
    local msg = mavlink:receive_chan()
    if msg == nil then
      break
    end
    local controls = decode(now, msg)
    if controls then
      newest = controls
      last_frame_at = now
      frames_in_window = frames_in_window + 1
    end
  end

  local armed = arming:is_armed()
  local mode = vehicle:get_mode()
  if not armed then
    if passing then
      text(MAV_SEVERITY_INFO, "disarmed: stopped passing")
      stop_passing(true)
    end
    hold_since = nil
  end

  -- our BRAKE hold: LAND when it is over; the pilot choosing another mode ends it
  -- (an elapsed time, never a deadline: ArduPilot's Lua integers are 32-bit, so 0x80000000
  -- and a masked difference are negative there, and a deadline compare never comes true)
  if hold_since ~= nil then
    if mode ~= MODE_BRAKE then
      hold_since = nil
    elseif elapsed_ms(now, hold_since) >= cfg.hold_ms then
      hold_since = nil
      land_or_disarm("hold over")
    end
  end

  local fresh = last_frame_at ~= nil and elapsed_ms(now, last_frame_at) < cfg.timeout_ms
  if passing then
    if mode ~= cfg.mode then
      -- the pilot or a ground station switched: that mode flies, at once
      stop_passing(false)
      text(MAV_SEVERITY_WARNING, string.format("mode %d: motors to ArduPilot", mode))
    elseif not fresh then
      take_over(now, string.format("no frame for %d ms", elapsed_ms(now, last_frame_at or now)))
      last_frame_at = nil
    else
      local why = envelope(now)
      if why ~= nil then
        take_over(now, why)
      end
    end
  elseif armed and mode == cfg.mode and newest ~= nil and fresh then
    if cfg.problem then
      if problem_said ~= cfg.problem then
        text(MAV_SEVERITY_CRITICAL, "not passing: " .. cfg.problem)
        problem_said = cfg.problem
      end
    elseif envelope(now) == nil then
      passing = true
      problem_said = nil
      hold_since = nil
      local where = {}
      for i = 1, N_MOTORS do
        where[i] = tostring(cfg.chans[i] + 1)
      end
      gcs:send_named_float("HXL_PASS", 1)
      text(MAV_SEVERITY_INFO, string.format("passing %d/%d on SERVO%s",
        cfg.sysid, cfg.compid, table.concat(where, ",")))
    end
  end

  if passing and newest ~= nil then
    write_outputs(newest)
  end
  if passing then
    follow_attitude(now)
  end

  if passing and cfg.hover ~= nil then
    if thx_at == nil or elapsed_ms(now, thx_at) >= THX_MS then
      gcs:send_named_float("HXL_THX", motors:get_throttle() - cfg.hover)
      thx_at = now
    end
  else
    thx_at = nil
  end

  if stats_at == nil then
    stats_at = now
  elseif elapsed_ms(now, stats_at) >= STATS_MS then
    local dt_s = elapsed_ms(now, stats_at) / 1000.0
    if frames_in_window > 0 then
      gcs:send_named_float("HXL_FPS", frames_in_window / dt_s)
      gcs:send_named_float("HXL_RUNS", runs_in_window / dt_s)
    end
    stats_at, frames_in_window, runs_in_window = now, 0, 0
  end

  return update, RUN_MS
end

text(MAV_SEVERITY_INFO, "bridge loaded")
return update, RUN_MS
