//! The web console's messages, JSON objects tagged by `type`: what the page sends (commands,
//! the control input, side-task answers) and what the runtime sends it (the fleet's state every
//! tick, errors, notices). A message that does not parse is answered with an [`ServerMessage::Error`]
//! naming what was wrong; it never stops the session.

use serde::{Deserialize, Serialize};

/// What the person's screen shows: the robot views or the side task, never both.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ConsoleView {
    Robots,
    SideTask,
}

impl ConsoleView {
    pub fn as_str(self) -> &'static str {
        match self {
            ConsoleView::Robots => "robots",
            ConsoleView::SideTask => "side_task",
        }
    }
}

/// From the page.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum ClientMessage {
    /// Look at (and drive, if it is under control) this robot.
    Select { robot: usize },
    /// Take control: answering the robot's request, or overriding it when it does not ask.
    TakeOver { robot: usize },
    /// Give control back to the robot's policy.
    HandBack { robot: usize },
    /// Reset the robot's scene: its episode ends, not a demonstration.
    Reset { robot: usize },
    /// The control input now, applied to the selected robot at every step while it is under
    /// control: end-effector velocity per axis in [-1, 1] of the action bound, and the gripper.
    Input { axes: [f32; 3], gripper_closed: bool },
    /// Switch the screen.
    View { view: ConsoleView },
    /// The side-task answer: the position of the odd character in item `item`.
    Answer { item: u64, position: usize },
    /// End the session now; what was collected is written.
    EndSession,
    /// Answered by a [`ServerMessage::Pong`] (latency measurement).
    Ping { id: u64 },
}

/// Why a page's message was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ProtocolError {
    #[error("message is not valid JSON for the console protocol: {detail} (message: {excerpt})")]
    Malformed { detail: String, excerpt: String },
    #[error("binary messages are not part of the console protocol; send JSON text")]
    Binary,
}

impl ClientMessage {
    /// Parses one text message from the page.
    pub fn parse(text: &str) -> Result<Self, ProtocolError> {
        serde_json::from_str(text).map_err(|e| ProtocolError::Malformed { detail: e.to_string(), excerpt: excerpt(text) })
    }
}

/// The first 120 characters of a message, for error replies and log lines.
pub fn excerpt(text: &str) -> String {
    let mut out: String = text.chars().take(120).collect();
    if text.chars().count() > 120 {
        out.push('…');
    }
    out
}

/// The gate's thresholds, drawn beside the uncertainty traces.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ThresholdLines {
    /// Task-uncertainty threshold, m^2.
    pub omega: f32,
    /// Policy-uncertainty threshold, (m/step)^2.
    pub gamma: f32,
}

/// Sent once on connecting: what does not change during the session.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Hello {
    pub experiment: String,
    pub environment: String,
    pub method: String,
    pub robots: usize,
    pub control_hz: f64,
    /// Whether the method takes a robot back from the operator at all (not unassisted).
    pub accepts_handback: bool,
    pub thresholds: Option<ThresholdLines>,
    /// The movable objects drawn in the schematic, in the order of [`RobotState::objects`].
    pub objects: Vec<String>,
    /// The subtasks in their usual order, for the progress bar.
    pub subtasks: Vec<String>,
    /// Metres per step at full deflection, per axis.
    pub max_step: [f32; 3],
    /// The camera views the console sends ([`ServerMessage::Frame`]); none where the
    /// environment has no cameras or the renderer could not start.
    #[serde(default)]
    pub cameras: Vec<String>,
    /// Where the gripper can go (low, high corners, m): the schematic's extent.
    #[serde(default)]
    pub workspace: Option<[[f32; 3]; 2]>,
    /// The destinations and other fixed things the schematic draws.
    #[serde(default)]
    pub fixtures: Vec<pato_sim_bridge::Fixture>,
    /// The session's cap in simulated seconds.
    pub session_seconds: f64,
}

/// One robot as its tile shows it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RobotState {
    /// resetting, autonomous, waiting, teleoperated or dead.
    pub status: String,
    pub episode: usize,
    pub step: usize,
    pub intended: String,
    pub subtask: String,
    /// The open request's reason (the red indicator), if it asks.
    pub asking: Option<String>,
    /// Its page drives it now (the green indicator).
    pub driven: bool,
    /// The page that holds it (took it over): only that page drives it.
    #[serde(default)]
    pub driver: Option<u64>,
    pub task_uncertainty: Option<f32>,
    pub policy_uncertainty: Option<f32>,
    /// End-effector position (m) and finger opening (0 closed .. 1 open).
    pub eef: [f32; 3],
    pub opening: f32,
    /// The gripper command the console sends while the person drives it.
    pub gripper_closed: bool,
    /// Positions of [`Hello::objects`] (m).
    pub objects: Vec<[f32; 3]>,
    /// The tasks this state is still consistent with.
    pub consistent: Vec<String>,
    /// While the person holds it (waiting or driven): whether the gate would take it back
    /// now; None when it is not held or the method has no gate to ask.
    #[serde(default)]
    pub handback_accepted: Option<bool>,
    /// The models its episode runs, where they change during the session (`console
    /// --continual`: D_pre's, then each background retraining's).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub models: Option<String>,
    /// The thresholds those models came with, where they differ from the session's start
    /// (`Hello::thresholds`): a background retraining recalibrates them.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub thresholds: Option<ThresholdLines>,
}

/// The current odd-character item: all characters alike but one.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SideTaskItem {
    pub id: u64,
    pub text: String,
}

/// The fleet at one tick.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ConsoleState {
    /// Simulated seconds since the session started.
    pub time: f64,
    /// The view and selection of the page that spoke last (the operator's, in the event log).
    pub view: ConsoleView,
    pub selected: usize,
    /// Every open page's own view and selection.
    #[serde(default)]
    pub pages: Vec<PageState>,
    pub robots: Vec<RobotState>,
    pub side_task: SideTaskItem,
    pub side_tasks_answered: usize,
    pub side_task_misses: usize,
    pub demonstrations: usize,
    /// Simulated seconds the clock fell behind real time so far (the machine was too slow).
    pub lag_seconds: f64,
}

/// One open page: what its person looks at.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PageState {
    pub id: u64,
    pub selected: usize,
    pub view: ConsoleView,
}

/// To the page.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum ServerMessage {
    Hello(Hello),
    State(ConsoleState),
    /// A message was refused (malformed, unknown, or not possible now).
    Error { message: String },
    /// Something the person should know (a hand-back refused, a success, a wrong task).
    /// `robot` is an index; texts for the person name robots from 1, as the page does.
    Notice { robot: Option<usize>, text: String },
    Pong { id: u64, time: f64 },
    /// The id the server gave this page's socket (in [`RobotState::driver`] and
    /// [`ConsoleState::pages`]); sent to that page alone, first.
    Welcome { page: u64, heartbeat_seconds: f64 },
    /// One camera view of a robot: a base64 JPEG, large (the selected robot's) or a thumbnail,
    /// of the state at simulated time `time`; `render_seconds` is the renderer's time for the
    /// request that made it (all of its cameras).
    Frame { robot: usize, camera: String, thumbnail: bool, time: f64, render_seconds: f64, jpeg: String },
    /// The session is over and written.
    Ended { summary: String },
}

impl ServerMessage {
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).expect("console messages serialise")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_client_message_kind_parses() {
        let cases = [
            (r#"{"type":"select","robot":2}"#, ClientMessage::Select { robot: 2 }),
            (r#"{"type":"take_over","robot":0}"#, ClientMessage::TakeOver { robot: 0 }),
            (r#"{"type":"hand_back","robot":1}"#, ClientMessage::HandBack { robot: 1 }),
            (r#"{"type":"reset","robot":3}"#, ClientMessage::Reset { robot: 3 }),
            (r#"{"type":"input","axes":[0.5,-1,0],"gripper_closed":true}"#, ClientMessage::Input { axes: [0.5, -1.0, 0.0], gripper_closed: true }),
            (r#"{"type":"view","view":"side_task"}"#, ClientMessage::View { view: ConsoleView::SideTask }),
            (r#"{"type":"view","view":"robots"}"#, ClientMessage::View { view: ConsoleView::Robots }),
            (r#"{"type":"answer","item":7,"position":4}"#, ClientMessage::Answer { item: 7, position: 4 }),
            (r#"{"type":"end_session"}"#, ClientMessage::EndSession),
            (r#"{"type":"ping","id":9}"#, ClientMessage::Ping { id: 9 }),
        ];
        for (text, expected) in cases {
            assert_eq!(ClientMessage::parse(text).unwrap(), expected, "{text}");
            // What the page sends is what the runtime reads back.
            assert_eq!(ClientMessage::parse(&serde_json::to_string(&expected).unwrap()).unwrap(), expected);
        }
    }

    #[test]
    fn bad_messages_are_refused_with_what_was_wrong() {
        let cases = [
            ("not json", "expected"),
            (r#"{"robot":1}"#, "type"),
            (r#"{"type":"fly","robot":1}"#, "unknown variant `fly`"),
            (r#"{"type":"take_over"}"#, "robot"),
            (r#"{"type":"take_over","robot":-1}"#, "invalid value"),
            (r#"{"type":"take_over","robot":1,"extra":true}"#, "unknown field `extra`"),
            (r#"{"type":"input","axes":[1,2],"gripper_closed":false}"#, "invalid length"),
            (r#"{"type":"view","view":"both"}"#, "unknown variant `both`"),
            (r#"[1,2,3]"#, "type"),
            ("", "EOF"),
        ];
        for (text, needle) in cases {
            let e = ClientMessage::parse(text).expect_err(text);
            let message = e.to_string();
            assert!(message.contains(needle), "{text}: {message}");
            assert!(message.contains(&excerpt(text)), "the reply quotes the message: {message}");
        }
        let long = "x".repeat(1000);
        let e = ClientMessage::parse(&long).unwrap_err().to_string();
        assert!(e.len() < 400 && e.contains('…'), "a long message is cut in the reply: {e}");
    }

    #[test]
    fn every_server_message_kind_is_tagged_and_round_trips() {
        let robot = RobotState {
            status: "waiting".into(),
            episode: 1,
            step: 40,
            intended: "stack_left".into(),
            subtask: "lift".into(),
            asking: Some("uncertain_task".into()),
            driven: false,
            driver: Some(2),
            task_uncertainty: Some(2e-3),
            policy_uncertainty: None,
            eef: [0.0, 0.1, 0.2],
            opening: 0.5,
            gripper_closed: true,
            objects: vec![[0.1, 0.0, 0.025]],
            consistent: vec!["stack_left".into(), "stack_right".into()],
            handback_accepted: Some(false),
            models: Some("round 1".into()),
            thresholds: Some(ThresholdLines { omega: 2e-3, gamma: 3e-4 }),
        };
        let messages = [
            ServerMessage::Hello(Hello {
                experiment: "blocks".into(),
                environment: "blocks".into(),
                method: "pato".into(),
                robots: 1,
                control_hz: 10.0,
                accepts_handback: true,
                thresholds: Some(ThresholdLines { omega: 1e-3, gamma: 2e-4 }),
                objects: vec!["middle".into()],
                subtasks: vec!["reach".into()],
                max_step: [0.015; 3],
                cameras: vec!["front".into()],
                workspace: Some([[-0.3, -0.3, 0.0], [0.3, 0.3, 0.4]]),
                fixtures: vec![pato_sim_bridge::Fixture { name: "plate".into(), centre: [0.2, 0.2, 0.006], half: [0.1, 0.1, 0.006] }],
                session_seconds: 240.0,
            }),
            ServerMessage::State(ConsoleState {
                time: 1.5,
                view: ConsoleView::Robots,
                selected: 0,
                pages: vec![PageState { id: 2, selected: 0, view: ConsoleView::SideTask }],
                robots: vec![robot],
                side_task: SideTaskItem { id: 3, text: "OOQO".into() },
                side_tasks_answered: 2,
                side_task_misses: 1,
                demonstrations: 0,
                lag_seconds: 0.0,
            }),
            ServerMessage::Error { message: "no".into() },
            ServerMessage::Notice { robot: Some(0), text: "hi".into() },
            ServerMessage::Welcome { page: 3, heartbeat_seconds: 1.5 },
            ServerMessage::Frame { robot: 1, camera: "front".into(), thumbnail: true, time: 2.0, render_seconds: 0.01, jpeg: "/9j/".into() },
            ServerMessage::Pong { id: 4, time: 2.0 },
            ServerMessage::Ended { summary: "done".into() },
        ];
        let tags = ["hello", "state", "error", "notice", "welcome", "frame", "pong", "ended"];
        assert_eq!(messages.len(), tags.len());
        for (m, tag) in messages.iter().zip(tags) {
            let json = m.to_json();
            let value: serde_json::Value = serde_json::from_str(&json).unwrap();
            assert_eq!(value["type"], tag, "{json}");
            assert_eq!(&serde_json::from_str::<ServerMessage>(&json).unwrap(), m);
        }
    }
}
