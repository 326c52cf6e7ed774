-- hexlink.lua -- ArduPilot bridge: hexlink's SET_ACTUATOR_CONTROL_TARGET -> Motor1..Motor6 PWM.
--
-- Copy to the SD card's APM/scripts/ (SITL: scripts/ of the working directory), set SCR_ENABLE 1
-- and reboot. docs/autopilots.md has the whole chain; fc/ardupilot/hexlink-sitl.parm the
-- parameters.
--
-- What it does, every run (about every 1 ms, ~210 runs/s measured on SITL):
--   * drains every queued SET_ACTUATOR_CONTROL_TARGET (id 139) frame;
--   * keeps only frames from HXL_SYSID/HXL_COMPID addressed to this vehicle (target_system =
--     MAV_SYSID / SYSID_THISMAV, target_component 1 or 0) with group_mlx 0 and six finite controls;
--   * while ArduPilot is armed, writes controls[0..5] in [0, 1] (clamped) to the outputs whose
--     SERVOn_FUNCTION is Motor1..Motor6 (33..38) as PWM between MOT_PWM_MIN and MOT_PWM_MAX,
--     with an override that expires after HXL_TIMEOUT_MS, so outputs fall back to ArduPilot's
--     own when frames stop;
--   * when frames stop for HXL_TIMEOUT_MS while passing, takes HXL_ACTION once:
--     0 none (outputs fall back; passing resumes when frames return),
--     1 disarm (default: stops the motors),
--     2 LAND mode (latched: no passing again until disarmed; disarm if LAND is refused);
--   * tells the ground station (STATUSTEXT) when it starts passing, when it times out, and when
--     it rejects a frame (at most one text per reason per 5 s), and once a second while frames
--     arrive sends NAMED_VALUE_FLOAT HXL_FPS (accepted frames/s) and HXL_RUNS (runs/s).
--
-- Facts this relies on (checked on ArduCopter 4.7 SITL):
--   * mavlink:receive_chan() returns ArduPilot's mavlink_message_t, not the wire frame:
--     checksum u16, magic, len, incompat, compat, seq, sysid, compid u8, msgid u24, then the
--     payload from byte 13 (1-based 13), MAVLink 2 zero-trimmed to `len` bytes.
--   * Every sender on every port reaches the script: the sender filter is ours.
--   * ArduPilot applies PWM overrides even disarmed: arming:is_armed() is the only interlock.
--   * Lua integers are 32-bit: the uint64 time_usec is skipped, never unpacked.

local MSG_ID = 139              -- SET_ACTUATOR_CONTROL_TARGET
local PAYLOAD_LEN = 43          -- time_usec u64, controls f32[8], group_mlx, target_system, target_component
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

local MAV_SEVERITY_CRITICAL = 2
local MAV_SEVERITY_WARNING = 4
local MAV_SEVERITY_INFO = 6
local MODE_LAND = 9             -- ArduCopter LAND

local ACTION_NONE, ACTION_DISARM, ACTION_LAND = 0, 1, 2

-- own parameters: table key 87, prefix HXL_
local PARAM_KEY = 87
local PARAM_PREFIX = "HXL_"
assert(param:add_table(PARAM_KEY, PARAM_PREFIX, 5), "hexlink: could not add param table 87 (key taken?)")
assert(param:add_param(PARAM_KEY, 1, "ENABLE", 1), "hexlink: could not add HXL_ENABLE")
assert(param:add_param(PARAM_KEY, 2, "TIMEOUT_MS", 100), "hexlink: could not add HXL_TIMEOUT_MS")
assert(param:add_param(PARAM_KEY, 3, "SYSID", 1), "hexlink: could not add HXL_SYSID")
assert(param:add_param(PARAM_KEY, 4, "COMPID", 191), "hexlink: could not add HXL_COMPID")
assert(param:add_param(PARAM_KEY, 5, "ACTION", ACTION_DISARM), "hexlink: could not add HXL_ACTION")

mavlink:init(QUEUE_LEN, 1)
mavlink:register_rx_msgid(MSG_ID)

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
  enable = 0, timeout_ms = 100, sysid = 1, compid = 191, action = ACTION_DISARM,
  own_sysid = 1, pwm_min = 1000, pwm_max = 2000, chans = nil, problem = nil,
}
local cfg_at = nil

local function read_config(now)
  cfg.enable = param_or("HXL_ENABLE", 0)
  cfg.timeout_ms = math.floor(math.max(20, math.min(2000, param_or("HXL_TIMEOUT_MS", 100))))
  cfg.sysid = math.floor(param_or("HXL_SYSID", 1))
  cfg.compid = math.floor(param_or("HXL_COMPID", 191))
  cfg.action = math.floor(param_or("HXL_ACTION", ACTION_DISARM))
  -- MAV_SYSID since ArduPilot 4.7, SYSID_THISMAV before
  cfg.own_sysid = math.floor(param:get("MAV_SYSID") or param_or("SYSID_THISMAV", 1))
  cfg.pwm_min = param_or("MOT_PWM_MIN", 0)
  cfg.pwm_max = param_or("MOT_PWM_MAX", 0)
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
local latched = false       -- timed out with LAND: no passing until disarmed
local last_frame_at = nil   -- millis of the newest accepted frame
local reject_text_at = {}   -- reason -> millis of its last text
local rejects_since_text = {}
local problem_said = nil
local stats_at = nil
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

-- decode one queued message; returns controls[1..6] or nil (rejected / not ours)
local function decode(now, msg)
  if msg == nil or #msg < HEADER_LEN then
    return nil
  end
  local _, magic, len, _, _, _, sysid, compid, msgid = string.unpack("<HBBBBBBBI3", msg, 1)
  if msgid ~= MSG_ID or (magic ~= 0xFD and magic ~= 0xFE) then
    return nil
  end
  if sysid ~= cfg.sysid or compid ~= cfg.compid then
    reject(now, "sender", sysid, compid, "not HXL_SYSID/COMPID")
    return nil
  end
  -- payload: exactly `len` bytes (the struct may carry more), zero-padded back to full length
  local n = math.min(len, PAYLOAD_LEN, #msg - HEADER_LEN)
  local payload = string.sub(msg, HEADER_LEN + 1, HEADER_LEN + n) .. string.rep("\0", PAYLOAD_LEN - n)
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
  for i = 1, N_MOTORS do
    -- a non-finite control means the sender is broken: drop the whole frame (a half-applied
    -- frame would tip the vehicle); the last good outputs hold until HXL_TIMEOUT_MS, then the
    -- timeout action runs. NaN never reaches an output.
    if not is_finite(controls[i]) then
      reject(now, "finite", sysid, compid, string.format("control %d not finite", i - 1))
      return nil
    end
  end
  return controls
end

local function write_outputs(controls)
  local span = cfg.pwm_max - cfg.pwm_min
  for i = 1, N_MOTORS do
    local u = math.max(0.0, math.min(1.0, controls[i]))
    local pwm = math.floor(cfg.pwm_min + u * span + 0.5)
    SRV_Channels:set_output_pwm_chan_timeout(cfg.chans[i], pwm, cfg.timeout_ms)
  end
end

local function timeout_action(now, silent_ms)
  if cfg.action == ACTION_DISARM then
    text(MAV_SEVERITY_CRITICAL, string.format("no frame for %d ms: disarming", silent_ms))
    arming:disarm()
  elseif cfg.action == ACTION_LAND then
    if vehicle:set_mode(MODE_LAND) then
      text(MAV_SEVERITY_CRITICAL, string.format("no frame for %d ms: LAND", silent_ms))
      latched = true
    else
      text(MAV_SEVERITY_CRITICAL, string.format("no frame for %d ms: LAND failed, disarm", silent_ms))
      arming:disarm()
    end
  else
    text(MAV_SEVERITY_CRITICAL, string.format("no frame for %d ms: outputs to ArduPilot", silent_ms))
  end
end

local function update()
  local now = now_ms()
  if cfg_at == nil or elapsed_ms(now, cfg_at) >= CONFIG_MS then
    read_config(now)
  end

  if cfg.enable == 0 then
    -- disabled: drop whatever is queued so nothing stale is applied when re-enabled
    while mavlink:receive_chan() do end
    passing, latched, last_frame_at = false, false, nil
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
  if not armed then
    if passing then
      text(MAV_SEVERITY_INFO, "disarmed: stopped passing")
    end
    passing, latched = false, false
  end

  if passing and (last_frame_at == nil or elapsed_ms(now, last_frame_at) >= cfg.timeout_ms) then
    passing = false
    timeout_action(now, elapsed_ms(now, last_frame_at or now))
    last_frame_at = nil
  elseif armed and not passing and not latched and newest ~= nil then
    if cfg.problem then
      if problem_said ~= cfg.problem then
        text(MAV_SEVERITY_CRITICAL, "not passing: " .. cfg.problem)
        problem_said = cfg.problem
      end
    else
      passing = true
      problem_said = nil
      local where = {}
      for i = 1, N_MOTORS do
        where[i] = tostring(cfg.chans[i] + 1)
      end
      text(MAV_SEVERITY_INFO, string.format("passing %d/%d on SERVO%s",
        cfg.sysid, cfg.compid, table.concat(where, ",")))
    end
  end

  if passing and newest ~= nil then
    write_outputs(newest)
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
